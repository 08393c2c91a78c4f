"""The named experiments of ``tdcr study`` get the thesis's defaults unless told otherwise."""

from __future__ import annotations

import pytest

from tdcr.experiments.named import named_study_config
from tdcr.plant import TwinConfig


def test_each_named_study_has_its_defaults_and_given_counts_win():
    twin = TwinConfig(seed=3)
    thesis = named_study_config("sample-complexity", twin, {"random": None})
    assert (thesis.seeds, thesis.episodes, thesis.evaluations) == (5, 300, 13)
    assert (thesis.spec.backend, thesis.spec.task, thesis.spec.reward_axes) == ("plant", "local", "xyz")
    assert thesis.spec.twin_config == twin.to_dict()
    local = named_study_config("local", twin, {"random": None})
    assert (local.seeds, local.episodes, local.evaluations, local.spec.task) == (1, 500, 13, "local")
    wide = named_study_config("global", twin, {"random": None}, seeds=2, episodes=40, eval_early=1.5)
    assert (wide.seeds, wide.episodes, wide.evaluations, wide.eval_early) == (2, 40, 20, 1.5)
    assert (wide.spec.task, wide.spec.reward_axes) == ("global", "xz")


def test_an_unknown_study_name_is_refused():
    with pytest.raises(ValueError, match=r"study must be one of \['sample-complexity', 'local', 'global'\]"):
        named_study_config("hysteresis", TwinConfig(), {})
