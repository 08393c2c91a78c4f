"""Objects refuse bad values when they are built, naming the field: RunSpec, the trial
executor, the SAC and warm-start configs, the twin config."""

from __future__ import annotations

import pytest

from tdcr.errors import TdcrError
from tdcr.experiments.trials import run_trials
from tdcr.plant import ConfigError, TwinConfig
from tdcr.policies.setup import RunSpec
from tdcr.sac.config import SacConfig, WarmStartConfig


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"backend": "bench"}, "RunSpec.backend must be one of"),
        ({"backend": "model"}, "RunSpec.model_path"),
        ({"task": "reach"}, "RunSpec.task must be one of"),
        ({"invalid_mode": "drop"}, "RunSpec.invalid_mode must be one of"),
        ({"reward_axes": "xw"}, "reward_axes must be letters"),
        ({"goal_mm": (1.0, 2.0)}, "RunSpec.goal_mm must be 3 finite numbers"),
        ({"goal_mm": (1.0, 2.0, float("nan"))}, "RunSpec.goal_mm"),
        ({"grid": 0}, "RunSpec.grid must be an integer >= 1"),
        ({"grid": 2.5}, "RunSpec.grid must be an integer"),
        ({"grid_extent": 1.5}, "RunSpec.grid_extent must be a finite number in"),
        ({"randomise_gain": 1.0}, "RunSpec.randomise_gain"),
        ({"randomise_delay_steps": -1}, "RunSpec.randomise_delay_steps"),
        ({"action_delay_steps": -1}, "RunSpec.action_delay_steps"),
        ({"motion_penalty": -0.1}, "RunSpec.motion_penalty"),
        ({"safety_max_step_mm": 0.0}, "RunSpec.safety_max_step_mm"),
        ({"safety_max_step_mm": True}, "RunSpec.safety_max_step_mm"),
        ({"twin_config": {"seed": -1}}, "seed must be an integer >= 0"),
    ],
)
def test_a_bad_run_spec_is_refused_at_construction_naming_the_field(fields, message):
    with pytest.raises(TdcrError, match=message):
        RunSpec(**{"backend": "plant", **fields})


def test_a_run_spec_from_json_gets_its_tuples_back():
    spec = RunSpec(backend="model", model_path="m.npz", ensemble_paths=["a.npz"], goal_mm=[1, 2, 3])
    assert spec.ensemble_paths == ("a.npz",) and spec.goal_mm == (1.0, 2.0, 3.0)
    assert RunSpec(**spec.to_dict()) == spec


def test_an_unknown_executor_is_refused_before_anything_runs(tmp_path):
    trial = {"folder": str(tmp_path / "never")}
    with pytest.raises(TdcrError, match=r"executor must be one of \['local', 'ray'\]. Got 'dask'"):
        run_trials([trial], executor="dask", progress=False)
    assert not (tmp_path / "never").exists()


@pytest.mark.parametrize(
    ("config", "message"),
    [
        ({"learning_rate": "fast"}, "learning_rate must be a number. Got 'fast'"),
        ({"learning_rate": 0.0}, "learning_rate must be > 0"),
        ({"batch_size": 64.0}, "batch_size must be an integer"),
        ({"policy_warmup": "yes"}, "policy_warmup must be true or false"),
        ({"net_arch": [64, "wide"]}, "net_arch must be a list of integers"),
        ({"ent_coef": "fast"}, "ent_coef must be a number or 'auto'"),
        ({"target_entropy": "auto_1"}, "target_entropy must be a number or 'auto'"),
    ],
)
def test_a_sac_config_of_the_wrong_type_or_value_is_refused(config, message):
    with pytest.raises(TdcrError, match=message):
        SacConfig.from_dict(config)
    assert SacConfig.from_dict({"ent_coef": "auto_0.1"}).ent_coef == "auto_0.1"


def test_a_warm_start_config_of_the_wrong_type_is_refused():
    with pytest.raises(TdcrError, match=r"prior_fraction must be a number\. Got '0\.5'"):
        WarmStartConfig.from_dict({"prior_fraction": "0.5"})
    with pytest.raises(TdcrError, match="prior_data must be a list of strings"):
        WarmStartConfig.from_dict({"prior_data": ["a.parquet", 3]})


def test_twin_config_refuses_bools_for_numbers_and_names_tracker_fields():
    with pytest.raises(ConfigError, match=r"youngs_modulus_pa must be a number\. Got True"):
        TwinConfig.from_dict({"youngs_modulus_pa": True})
    with pytest.raises(ConfigError, match="seed must be an integer"):
        TwinConfig.from_dict({"seed": True})
    with pytest.raises(ConfigError, match=r"tracker\.dropout_edge_radius_mm must be a number"):
        TwinConfig.from_dict({"tracker": {"dropout_edge_radius_mm": [68]}})
    with pytest.raises(ConfigError, match=r"tracker\.tension_noise_n must be a finite number"):
        TwinConfig.from_dict({"tracker": {"tension_noise_n": float("nan")}})
    with pytest.raises(ConfigError, match="tip_load_n must be a list of finite numbers"):
        TwinConfig.from_dict({"tip_load_n": [0.0, True, 0.0]})
    assert isinstance(TdcrError("x"), ValueError)  # callers may catch either
