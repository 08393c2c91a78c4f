# Two commands do all set-up on a fresh machine:
#   make demo   create .venv, install, run the main job (writes runs/demo/)
#   make test   create .venv, install, lint, run the test suite
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
ROS_STAMP := $(VENV)/.ros-installed
DEMO_OUT ?= runs/demo
PYTEST_ARGS ?=

.PHONY: demo test lint install ros clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): $(BIN)/python pyproject.toml constraints.txt
	$(BIN)/python -m pip install --quiet -c constraints.txt -e ".[test,ray,bench]"
	touch $(STAMP)

install: $(STAMP)

# ROS 1 for the bench tests: Debian's packages (apt-get, skipped when installed) and only
# the ROS modules made importable from the venv (scripts/ros-setup.sh says how).
$(ROS_STAMP): $(STAMP) scripts/ros-setup.sh
	bash scripts/ros-setup.sh $(VENV)
	touch $(ROS_STAMP)

ros: $(ROS_STAMP)

demo: $(STAMP)
	$(BIN)/tdcr pipeline --profile quick --out $(DEMO_OUT)

lint: $(STAMP)
	$(BIN)/ruff check tdcr tests benchmarks
	$(BIN)/ruff format --check tdcr tests benchmarks

test: lint $(ROS_STAMP)
	$(BIN)/python -m pytest -n 2 $(PYTEST_ARGS)

clean:
	rm -rf $(VENV) runs .pytest_cache .ruff_cache
