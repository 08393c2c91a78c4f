"""The package layout stays as docs/layout.md describes it: a pipeline of stages, data flowing
forward, command-line modules as thin doors that nothing in the library goes through, and
modules of one job each (a long one says why in its docstring).

The import graph is read from the source (every ``import`` statement, module-level or
inside a function), so a lazy import cannot hide a cycle.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "tdcr"
STAGES = (
    "plant",
    "sysid",
    "experts",
    "control",
    "envs",
    "policies",
    "sac",
    "imitation",
    "apg",
    "experiments",
    "report",
)
"""The pipeline's order: a stage may import its own package and the stages before it, its
command-line modules included (a command of a later stage is mounted by the root, ``tdcr.cli``)."""
ORCHESTRATORS = {"tdcr.experiments.pipeline"}
"""The pipeline runs every stage, the report included, so it may import them all (through
their libraries: it imports no command-line module either)."""


LONG_MODULE_LINES = 350
"""A module longer than this does several jobs unless its docstring has a line that starts
with ``Long module:`` and gives the reason it is one job."""
LONG_MODULE_MARKER = "Long module:"


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph() -> dict[str, set[str]]:
    """Every tdcr module → the tdcr modules it imports (``from a import b`` counts ``a.b``
    when ``b`` is a module)."""
    modules = {module_name(path): path for path in PACKAGE.rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        targets: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets.add(node.module)
                targets.update(f"{node.module}.{alias.name}" for alias in node.names)
            elif isinstance(node, ast.Import):
                targets.update(alias.name for alias in node.names)
        graph[name] = {target for target in targets if target in modules and target != name}
    return graph


def stage_of(module: str) -> int | None:
    parts = module.split(".")
    return STAGES.index(parts[1]) if len(parts) > 1 and parts[1] in STAGES else None


def is_cli(module: str) -> bool:
    """Command-line modules: ``cli``, ``*_cli`` (a stage's second command group) and ``clitools``."""
    name = module.rsplit(".", 1)[-1]
    return name in {"cli", "clitools"} or name.endswith("_cli")


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of modules (a package importing its own submodules is not one), or None."""
    state: dict[str, str] = {}

    def visit(module: str, path: list[str]) -> list[str] | None:
        state[module] = "open"
        for target in sorted(graph[module]):
            if target.startswith(module + "."):
                continue  # a package's __init__ re-exporting its modules
            if state.get(target) == "open":
                return [*path[path.index(target) :], target]
            if target not in state and (cycle := visit(target, [*path, target])):
                return cycle
        state[module] = "done"
        return None

    for module in sorted(graph):
        if module not in state and (cycle := visit(module, [module])):
            return cycle
    return None


def test_the_import_graph_has_no_cycle():
    assert find_cycle(import_graph()) is None


def test_no_library_module_imports_a_command_line_module():
    offenders = [
        f"{module} -> {target}"
        for module, targets in import_graph().items()
        if not is_cli(module)
        for target in targets
        if is_cli(target)
    ]
    assert offenders == []


def test_stages_import_only_themselves_and_earlier_stages():
    offenders = [
        f"{module} -> {target}"
        for module, targets in import_graph().items()
        if module not in ORCHESTRATORS and stage_of(module) is not None
        for target in targets
        if stage_of(target) is not None and stage_of(target) > stage_of(module)
    ]
    assert offenders == []


def says_why_it_is_long(source: str) -> bool:
    docstring = ast.get_docstring(ast.parse(source)) or ""
    return any(line.strip().startswith(LONG_MODULE_MARKER) for line in docstring.splitlines())


def long_modules_without_a_reason() -> list[str]:
    """``path (lines)`` of every module over :data:`LONG_MODULE_LINES` lines whose docstring
    does not say why."""
    offenders = []
    for path in sorted(PACKAGE.rglob("*.py")):
        source = path.read_text()
        lines = len(source.splitlines())
        if lines > LONG_MODULE_LINES and not says_why_it_is_long(source):
            offenders.append(f"{path.relative_to(PACKAGE.parent).as_posix()} ({lines})")
    return offenders


def test_every_long_module_says_why_it_is_one_job():
    offenders = long_modules_without_a_reason()
    assert offenders == [], f"split these or add a '{LONG_MODULE_MARKER} <reason>' docstring line"


@pytest.mark.parametrize(
    ("source", "expected"),
    [
        ('"""Does one thing.\n\nLong module: one file format, kept whole."""\n', True),
        ('"""Does one thing.\n\n    Long module: indented in the docstring."""\n', True),
        ('"""Does several things."""\n', False),
        ('# Long module: a comment is not the docstring\n"""Does several things."""\n', False),
        ("x = 1\n", False),
    ],
)
def test_the_long_module_marker_is_read_from_the_docstring(source, expected):
    assert says_why_it_is_long(source) is expected


@pytest.mark.parametrize(
    ("graph", "expected"),
    [
        ({"tdcr.a": {"tdcr.b"}, "tdcr.b": {"tdcr.a"}}, ["tdcr.a", "tdcr.b", "tdcr.a"]),
        ({"tdcr.a": {"tdcr.b"}, "tdcr.b": set()}, None),
        ({"tdcr.p": {"tdcr.p.m"}, "tdcr.p.m": {"tdcr.p"}}, None),
    ],
)
def test_the_cycle_finder_finds_cycles(graph, expected):
    assert find_cycle(graph) == expected


def allowed_in_docstring(package: str) -> list[str]:
    """The stages a package's docstring says it may import (its ``May import:`` sentence)."""
    docstring = ast.get_docstring(ast.parse((PACKAGE / package / "__init__.py").read_text())) or ""
    sentence = docstring.split("May import:", 1)[1].split(".")[0] if "May import:" in docstring else ""
    return [word for word in sentence.replace(",", " ").split() if word in STAGES]


@pytest.mark.parametrize("position", range(len(STAGES)))
def test_each_stage_says_what_it_may_import(position):
    assert allowed_in_docstring(STAGES[position]) == list(STAGES[:position])
