"""TwinConfig: derived quantities, validation with clear messages, JSON round trip."""

from __future__ import annotations

import json
import math

import mujoco
import pytest
from hypothesis import given
from hypothesis import strategies as st

from tdcr.plant import ConfigError, TwinConfig
from tdcr.plant.mjcf import build_mjcf


def test_bending_stiffness_of_the_tube():
    config = TwinConfig()
    second_moment = math.pi / 64 * (0.006**4 - 0.004**4)
    assert config.bending_stiffness_nm2 == pytest.approx(30e6 * second_moment)
    assert config.bending_stiffness_nm2 == pytest.approx(1.5e-3, rel=0.03)
    assert config.joint_stiffness_nm_rad == pytest.approx(config.bending_stiffness_nm2 / 0.01)
    assert config.substeps == 10


def test_round_trip_through_json(tmp_path):
    config = TwinConfig(seed=5, tip_load_n=(0.1, 0.0, 0.0), wall_x_m=0.04)
    path = tmp_path / "twin.json"
    config.save(path)
    assert TwinConfig.load(path) == config


def test_unknown_key_is_an_error_that_names_it(tmp_path):
    path = tmp_path / "twin.json"
    path.write_text(json.dumps({"youngs_modulus": 1e6}))
    with pytest.raises(ConfigError, match=r"twin\.json.*unknown key\(s\) \['youngs_modulus'\]"):
        TwinConfig.load(path)


def test_unknown_tracker_key_is_an_error():
    with pytest.raises(ConfigError, match=r"tracker.*noise"):
        TwinConfig.from_dict({"tracker": {"noise": 1}})


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("youngs_modulus_pa", -1.0, "youngs_modulus_pa must be a finite number > 0"),
        ("transport_delay_s", math.nan, "transport_delay_s must be a finite number >= 0"),
        ("n_segments", 1, "n_segments must be an integer >= 2"),
        ("physics_timestep_s", 0.002, "not an integer multiple"),
        ("inner_diameter_m", 0.007, "must be smaller than outer_diameter_m"),
    ],
)
def test_out_of_range_values_are_refused(field, value, message):
    with pytest.raises(ConfigError, match=message):
        TwinConfig(**{field: value})


def test_unreadable_file_is_a_config_error(tmp_path):
    path = tmp_path / "broken.json"
    path.write_text("{not json")
    with pytest.raises(ConfigError, match=r"broken\.json"):
        TwinConfig.load(path)


@given(
    st.dictionaries(
        st.sampled_from(["seed", "youngs_modulus_pa", "n_segments", "pretension_n", "oops"]),
        st.one_of(st.integers(-5, 50), st.floats(allow_nan=True), st.text("ab1", max_size=3)),
    )
)
def test_from_dict_either_builds_or_raises_config_error(values):
    try:
        config = TwinConfig.from_dict(values)
    except ConfigError:
        return
    assert {key: getattr(config, key) for key in values} == values


def test_exported_mjcf_compiles_with_the_configured_structure():
    config = TwinConfig(n_segments=8)
    model = mujoco.MjModel.from_xml_string(build_mjcf(config))
    assert model.njnt == 2 * 8
    assert model.ntendon == 4
    assert model.nu == 8  # 4 drives + 4 force-free encoder replicas
    assert model.opt.timestep == pytest.approx(config.physics_timestep_s)
