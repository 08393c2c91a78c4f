"""TwinConfig: derived quantities, validation with clear messages, JSON round trip."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import mujoco
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from tdcr.plant import ConfigError, TrackerConfig, TwinConfig
from tdcr.plant.config import SectionConfig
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


# --- sections -------------------------------------------------------------------------------------
TWO_SECTIONS = (SectionConfig(0.1, 10), SectionConfig(0.1, 10, tendon_angle_deg=45.0))


def test_a_file_without_sections_means_what_it_meant(tmp_path):
    """Files written before sections (and events) existed: any subset of the old fields, no
    ``sections`` key. They load as the single-section twin without events, and the default's
    JSON form is the old one."""
    path = tmp_path / "old.json"
    path.write_text(json.dumps({"seed": 4, "youngs_modulus_pa": 25e6, "tracker": {"position_noise_mm": 0.2}}))
    config = TwinConfig.load(path)
    assert config == TwinConfig(seed=4, youngs_modulus_pa=25e6, tracker=TrackerConfig(position_noise_mm=0.2))
    assert config.sections == () and config.joint_sensor is False and config.events == ()
    assert not {"sections", "joint_sensor", "events"} & set(config.to_dict())
    old_fields = {f.name for f in dataclasses.fields(TwinConfig)} - {"sections", "joint_sensor", "events"}
    assert set(TwinConfig().to_dict()) == old_fields


def test_a_two_section_config_round_trips_through_json(tmp_path):
    config = TwinConfig(sections=TWO_SECTIONS, joint_sensor=True, seed=2)
    path = tmp_path / "two.json"
    config.save(path)
    assert json.loads(path.read_text())["sections"][1] == {
        "length_m": 0.1,
        "n_segments": 10,
        "tendon_angle_deg": 45.0,
        "outer_diameter_m": None,
        "inner_diameter_m": None,
        "youngs_modulus_pa": None,
    }
    assert TwinConfig.load(path) == config
    assert TwinConfig(sections=list(TWO_SECTIONS)) == TwinConfig(sections=TWO_SECTIONS)  # a list will do
    example = TwinConfig.load(Path(__file__).parents[1] / "examples" / "two_section.json")
    assert example.sections == TWO_SECTIONS and example.joint_sensor


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"sections": (SectionConfig(0.1, 10), SectionConfig(0.05, 10, 45.0))}, "add up to 0.15 m"),
        ({"sections": (SectionConfig(0.1, 10), SectionConfig(0.1, 8, 45.0))}, "n_segments add up to 18"),
        (
            {"sections": (SectionConfig(0.1, 10), SectionConfig(0.1, 10, 90.0))},
            r"same angle \(0.0° and 90.0°",
        ),
        ({"sections": (SectionConfig(-0.1, 10), SectionConfig(0.3, 10, 45.0))}, r"sections\[0\]\.length_m"),
        ({"sections": (SectionConfig(0.1, 10, outer_diameter_m=0.003), TWO_SECTIONS[1])}, "inner diameter"),
        ({"sections": (), "joint_sensor": True}, "joint_sensor needs two or more sections"),
    ],
)
def test_sections_that_do_not_fit_are_refused(changes, message):
    with pytest.raises(ConfigError, match=message):
        TwinConfig(**{"sections": TWO_SECTIONS, **changes})


@pytest.mark.parametrize(
    ("sections", "message"),
    [
        ([{"length_m": 0.2, "n_segments": 20, "angle": 3}], r"sections\[0\]: unknown key\(s\) \['angle'\]"),
        ([0.2], r"sections\[0\] must be an object"),
        ({"length_m": 0.2}, "sections must be a list"),
        ([{"length_m": 0.2}], r"sections\[0\]: .*n_segments"),
        ([{"length_m": "long", "n_segments": 20}], r"sections\[0\]\.length_m must be a number"),
    ],
)
def test_malformed_sections_in_a_file_are_config_errors(sections, message):
    with pytest.raises(ConfigError, match=message):
        TwinConfig.from_dict({"sections": sections})


def test_perturbed_scales_a_sections_own_modulus_too():
    own = (SectionConfig(0.1, 10, youngs_modulus_pa=60e6), TWO_SECTIONS[1])
    stiff = TwinConfig(sections=own).perturbed(stiffness=0.5)
    assert stiff.sections[0].youngs_modulus_pa == pytest.approx(90e6)
    assert stiff.sections[1].youngs_modulus_pa is None
    assert stiff.youngs_modulus_pa == pytest.approx(45e6)


def test_two_section_mjcf_routes_the_distal_tendons_through_the_proximal_spacers():
    config = TwinConfig(sections=TWO_SECTIONS, joint_sensor=True)
    model = mujoco.MjModel.from_xml_string(build_mjcf(config))
    assert model.njnt == 2 * 20
    assert model.ntendon == 8
    assert model.nu == 16  # 8 drives + 8 encoder replicas
    sites = [model.site(i).name for i in range(model.nsite)]
    assert sum(name.startswith("hole10_") for name in sites) == 8  # the proximal section's last spacer
    assert sum(name.startswith("hole11_") for name in sites) == 4
    assert "section1_end" in sites
    # A spatial tendon's sites: the holder and every hole up to its section's end.
    assert model.tendon_num[model.tendon("A1").id] == 1 + 10
    assert model.tendon_num[model.tendon("A2").id] == 1 + 20
    # Both sections keep the tube's EI/l (here the same tube and segment length as the default).
    np.testing.assert_allclose(model.jnt_stiffness, config.joint_stiffness_nm_rad * 1.15, rtol=1e-5)
