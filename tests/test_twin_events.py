"""Scheduled changes of the twin (:mod:`tdcr.plant.events`): each does what its physics says,
on schedule, survives a reset, and is undone by restoring the initial state."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from tdcr.plant import ConfigError, TwinConfig
from tdcr.plant.events import TwinEvent
from tdcr.plant.twin import MujocoTwin, settled_positions_mm

QUIET = dataclasses.replace(
    TwinConfig(),
    tendon_friction_n=0.0,
    creep_stiffness_ratio=0.0,
    tracker=dataclasses.replace(TwinConfig().tracker, position_noise_mm=0.0, dropout_max_probability=0.0),
)
"""The twin without stiction, creep, noise or dropouts: its settled tip is a function of the command."""


def settled_tip(command: tuple[float, float], *events: TwinEvent, config: TwinConfig = QUIET) -> np.ndarray:
    """The true tip after a tension reset and a 4 s hold of ``command``, with ``events`` from t = 0."""
    twin = MujocoTwin(dataclasses.replace(config, events=events))
    twin.reset()
    twin.hold(command, 4.0)
    return twin.tip_position_mm()


def test_slack_in_the_pulled_tendon_takes_that_much_of_its_pull():
    """Tendon A pulled 6 mm with 2 mm of slack bends the backbone as A pulled 4 mm without:
    the released antagonist D carries no tension either way (tendons only pull), so the
    pulled tendon's effective set-point alone sets the shape."""
    slack = settled_tip((6.0, 0.0), TwinEvent(0.0, "tendon_slack", 2.0, "A"))
    np.testing.assert_allclose(slack, settled_tip((4.0, 0.0)), atol=0.05)
    assert np.linalg.norm(settled_tip((6.0, 0.0)) - slack) > 10.0  # 2 mm of pull moves the tip > 10 mm


def test_a_softer_pulled_tendon_bends_less_as_two_springs_in_series_do():
    """Tendon A (stiffness f·k) in series with the backbone (k_b): its pull shares the motor's
    displacement c, so the bend ∝ c·f·k / (f·k + k_b) and x(f)/x(1) = f(1 + r)/(f + r), r = k_b/k.
    r from f = 1/2 predicts f = 1/4 (within 3 %: the bend is not exactly proportional to x);
    softening the released tendon D changes nothing (it is slack)."""
    full = settled_tip((8.0, 0.0))[0]
    half = settled_tip((8.0, 0.0), TwinEvent(0.0, "tendon_stiffness", 0.5, "A"))[0]
    quarter = settled_tip((8.0, 0.0), TwinEvent(0.0, "tendon_stiffness", 0.25, "A"))[0]
    share = half / full  # = (1 + r) / (1 + 2r)
    r = (1 - share) / (2 * share - 1)
    assert quarter / full == pytest.approx(0.25 * (1 + r) / (0.25 + r), rel=0.03)
    released = settled_tip((8.0, 0.0), TwinEvent(0.0, "tendon_stiffness", 0.25, "D"))[0]
    assert released == pytest.approx(full, abs=0.01)


def test_a_tip_payload_pulls_a_bent_tip_back_toward_the_vertical_the_more_the_heavier():
    """The backbone hangs down (gravity along its rest axis): a payload leaves the straight
    robot where it is and pulls a bent tip down and in."""
    straight = settled_tip((0.0, 0.0))
    np.testing.assert_allclose(
        settled_tip((0.0, 0.0), TwinEvent(0.0, "tip_payload", 0.006)), straight, atol=0.01
    )
    bent = [settled_tip((8.0, 0.0), TwinEvent(0.0, "tip_payload", mass)) for mass in (0.0, 0.002, 0.006)]
    x, z = [tip[0] for tip in bent], [tip[2] for tip in bent]
    assert x[0] > x[1] > x[2] and z[0] > z[1] > z[2]
    twin = MujocoTwin(dataclasses.replace(QUIET, events=(TwinEvent(0.0, "tip_payload", 0.003),)))
    before = twin.model.body_mass.copy()
    twin.reset()
    assert twin.model.body_mass.sum() - before.sum() == pytest.approx(0.003)


def test_a_loaded_tip_rings_past_the_default_hold_and_a_long_averaged_hold_reads_its_rest():
    """20 g at the tip rings at about 2 s a period for 10–15 s (docs/twin.md): the default 3 s
    reading of the settled position is still mid-swing (measured 9 mm from the rest at 0.67 of
    the limit on both motors), while 20 s simulated in full and averaged over the last 2 s (one
    period) is within 0.1 mm of 30 s. The default is one reset and a 3 s hold, bit for bit."""
    loaded = TwinConfig(events=(TwinEvent(0.0, "tip_payload", 0.02),))
    command = (5.36, 5.36)
    rest = settled_positions_mm(loaded, command, 30.0, average_s=2.0)
    np.testing.assert_allclose(settled_positions_mm(loaded, command, 20.0, average_s=2.0), rest, atol=0.1)
    assert np.linalg.norm(settled_positions_mm(loaded, command)[:3] - rest[:3]) > 3.0
    twin = MujocoTwin(loaded)
    twin.reset()
    twin.hold(command, 3.0)
    assert np.array_equal(settled_positions_mm(loaded, command), twin.tracked_position_mm())


def test_events_happen_on_schedule_stay_through_a_reset_and_restore_undoes_them():
    """An event at 6 s of the twin's clock (2 s after the 4 s reset): readings before it are the
    unchanged twin's, bit for bit; after it the tip differs; a tension reset keeps it (a payload
    stays on); restoring the initial state undoes it and it happens again at 6 s, bit for bit."""
    config = TwinConfig(events=(TwinEvent(6.0, "tip_payload", 0.006),))

    def run(twin: MujocoTwin) -> list[np.ndarray]:
        twin.reset()
        return [twin.step((8.0, 0.0)).position_mm for _ in range(200)]

    changed, plain = MujocoTwin(config), MujocoTwin(TwinConfig())
    first, nominal = run(changed), run(plain)
    start = changed.time_s - 200 * changed.config.control_period_s  # the clock when stepping began
    before = int(np.ceil((6.0 - start) / changed.config.control_period_s))
    assert 0 < before < 200
    for a, b in zip(first[:before], nominal[:before], strict=True):
        np.testing.assert_array_equal(a, b)
    assert np.linalg.norm(first[-1] - nominal[-1]) > 2.0  # 6 g on a tip bent 8 mm: several mm
    assert changed.model.body_mass.sum() > plain.model.body_mass.sum()
    changed.reset()
    assert changed.model.body_mass.sum() > plain.model.body_mass.sum()
    changed.restore_initial_state(0)
    plain.restore_initial_state(0)
    np.testing.assert_array_equal(changed.model.body_mass, plain.model.body_mass)
    again = run(changed)
    for a, b in zip(again, first, strict=True):
        np.testing.assert_array_equal(a, b)


def test_a_bent_hold_jumps_the_clock_and_leaves_the_creep_behind():
    """An hour at (8, 0) mm: the clock jumps by 3,600 s and the rest pose after it has crept
    toward the held side (the thesis's fig. 4.1 effect, several mm on the default twin)."""
    hold = TwinEvent(5.0, "bent_hold", 3600.0, command_mm=(8.0, 0.0))
    twin, plain = MujocoTwin(TwinConfig(events=(hold,))), MujocoTwin(TwinConfig())
    for plant in (twin, plain):
        plant.reset()
        for _ in range(400):  # 10 s at rest: the hold happens at 5 s
            plant.step((0.0, 0.0))
    assert twin.time_s - plain.time_s == pytest.approx(3600.0, abs=1e-6)
    assert twin.tip_position_mm()[0] - plain.tip_position_mm()[0] > 1.0


@pytest.mark.parametrize(
    ("event", "message"),
    [
        ({"at_s": 1.0, "kind": "earthquake", "value": 1.0}, "kind is one of"),
        ({"at_s": -1.0, "kind": "tip_payload", "value": 0.01}, "at_s must be a finite number >= 0"),
        ({"at_s": 1.0, "kind": "tip_payload", "value": 0.01, "tendon": "A"}, "only of one"),
        ({"at_s": 1.0, "kind": "tendon_slack", "value": 1.0}, "'tendon' names the tendon"),
        ({"at_s": 1.0, "kind": "tendon_stiffness", "value": 0.0, "tendon": "A"}, "a factor > 0"),
        ({"at_s": 1.0, "kind": "bent_hold", "value": 60.0}, "'command_mm' is the held command"),
        ({"at_s": 1.0, "kind": "tip_payload", "value": 0.01, "when": 2}, "unknown key"),
    ],
)
def test_an_event_that_cannot_happen_is_refused_naming_the_field(tmp_path, event, message):
    path = tmp_path / "twin.json"
    path.write_text(json.dumps({"events": [event]}))
    with pytest.raises(ConfigError, match=message):
        TwinConfig.load(path)


def test_events_round_trip_through_a_config_file_and_name_the_twins_tendons(tmp_path):
    events = (
        TwinEvent(60.0, "tendon_slack", 1.5, "B"),
        TwinEvent(120.0, "bent_hold", 600.0, "", (8.0, -4.0)),
    )
    config = TwinConfig(events=events)
    config.save(tmp_path / "twin.json")
    assert TwinConfig.load(tmp_path / "twin.json") == config
    assert "events" not in TwinConfig().to_dict()  # a twin without events writes what it always did
    with pytest.raises(ConfigError, match=r"events name tendons \['B1'\]"):
        MujocoTwin(TwinConfig(events=(TwinEvent(1.0, "tendon_slack", 1.0, "B1"),)))
