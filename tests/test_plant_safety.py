"""The safety layer: no limit is ever exceeded, whatever is asked of it."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import ScriptedPlant, TensionPlant
from hypothesis import given, settings
from hypothesis import strategies as st

from tdcr.plant import MujocoTwin, Reading, SensorFaultError
from tdcr.plant.safety import SafePlant, SafetyConfig, safe_plant, safe_twin


def adversarial_commands(rng: np.random.Generator, n: int) -> list:
    kinds = rng.integers(0, 6, n)
    extremes = np.array([1e9, -1e9, 8.0, -8.0, 0.0])
    commands: list = []
    for k, kind in enumerate(kinds):
        if kind == 0:
            commands.append(rng.normal(0, 20, 2))
        elif kind == 1:
            commands.append(rng.choice(extremes, 2))
        elif kind == 2:
            commands.append(np.array([np.nan, 1.0]) if k % 2 else np.array([np.inf, -np.inf]))
        elif kind == 3:
            commands.append(np.full(2, 8.0 if k % 2 else -8.0))  # bang-bang
        elif kind == 4:
            commands.append("not a command")
        else:
            commands.append(rng.uniform(-8, 8, 2))
    return commands


@pytest.mark.slow
def test_a_million_adversarial_actions_never_exceed_a_limit():
    plant = TensionPlant(invalid_steps=set(range(5000, 5030)))
    safe = SafePlant(plant, SafetyConfig(max_step_mm=2.0, tension_limit_n=1.5, watchdog_steps=20))
    safe.reset()
    rng = np.random.default_rng(0)
    previous = np.zeros(2)
    resets_before = plant.resets
    over_tension = 0
    for _chunk in range(10):
        for command in adversarial_commands(rng, 100_000):
            resets = plant.resets
            safe.step(command)
            sent = plant.sent[-1]
            assert np.all(np.isfinite(sent))
            assert np.all(np.abs(sent) <= 8.0)
            assert np.all(np.abs(sent - previous) <= 2.0 + 1e-12)
            # 0.15 + 0.2·|u| > 1.5 N exactly when |u| > 6.75 mm: such a reading, and only
            # such a reading, is answered by a safe stop in the same step.
            exceeded = 0.15 + 0.2 * float(np.abs(sent).max()) > 1.5
            over_tension += exceeded
            assert ("tension_stop" in safe.last_interventions) == exceeded
            assert (plant.resets > resets) == (safe.last_stop is not None)
            previous = np.zeros(2) if plant.resets > resets else sent
        plant.sent.clear()
    counts = safe.interventions
    assert plant.steps == 1_000_000
    assert counts["non_finite_held"] > 0 and counts["clipped"] > 0 and counts["rate_limited"] > 0
    assert counts["tension_stop"] == over_tension > 0
    assert counts["watchdog_stop"] == 1
    assert plant.resets - resets_before == counts["tension_stop"] + counts["watchdog_stop"]


def test_tension_above_the_limit_stops_safely_with_a_reset():
    plant = TensionPlant()
    safe = SafePlant(plant, SafetyConfig(max_step_mm=8.0, tension_limit_n=1.0))
    safe.reset()
    safe.step((2.0, 0.0))  # 0.55 N: fine
    assert safe.last_interventions == []
    safe.step((5.0, 0.0))  # 1.15 N: stop
    assert safe.last_interventions == ["tension_stop"]
    assert plant.resets == 2
    safe.step((8.0, 0.0))  # after the stop the rate limit starts again from 0
    assert plant.sent[-1][0] == 8.0


def test_watchdog_stops_when_the_tracker_is_lost():
    plant = ScriptedPlant(invalid_steps=set(range(1, 100)))
    safe = SafePlant(plant, SafetyConfig(watchdog_steps=5))
    safe.reset()
    stops = [safe.step((0.0, 0.0)) for _ in range(5)]
    assert safe.interventions["watchdog_stop"] == 1
    assert stops[-1].valid  # the reset's reading


def test_interventions_reach_the_env_info():
    from tdcr.envs import LocalTask, PlantBackend, ReachEnv

    env = ReachEnv(
        PlantBackend(SafePlant(ScriptedPlant(), SafetyConfig(max_step_mm=1.0)), action_delay_steps=0),
        LocalTask(np.array([10.0, 0.0, -195.0])),
    )
    env.reset(seed=0)
    info = env.step(np.array([1.0, 0.0]))[4]
    assert info["safety_interventions"] == ["rate_limited"]
    assert info["position_mm"][0] == pytest.approx(5.0)  # 1 mm sent, not 8


def test_rate_limit_ramps_a_step_command_on_the_twin():
    safe = SafePlant(MujocoTwin(), SafetyConfig(max_step_mm=1.0))
    safe.reset()
    sent = [safe.step((8.0, -8.0)).command_mm for _ in range(10)]
    np.testing.assert_allclose([s[0] for s in sent], [1, 2, 3, 4, 5, 6, 7, 8, 8, 8])
    np.testing.assert_allclose([s[1] for s in sent], [-1, -2, -3, -4, -5, -6, -7, -8, -8, -8])


class FaultyPlant(ScriptedPlant):
    """A scripted plant whose reading of chosen steps (1-based) gets the given fields replaced."""

    def __init__(self, faults: dict[int, dict]) -> None:
        super().__init__()
        self.faults = faults

    def step(self, command) -> Reading:
        reading = super().step(command)
        fields = {**vars(reading), **self.faults.get(self.steps, {})}
        fields.pop("position_rejected")
        return Reading(**fields)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("field", ["tendon_tension_n", "tendon_displacement_mm"])
def test_a_non_finite_measurement_stops_safely_and_is_counted(field, bad):
    plant = FaultyPlant({3: {field: np.array([0.15, bad, 0.15, 0.15])}})
    safe = SafePlant(plant)
    safe.reset()
    for _ in range(2):
        assert safe.step((1.0, 0.0)).valid and safe.last_stop is None
    reading = safe.step((1.0, 0.0))  # step 3: the faulty reading
    assert safe.last_interventions == ["non_finite_stop"]
    assert safe.interventions["non_finite_stop"] == 1 and plant.resets == 2
    assert np.isnan(safe.last_stop.reading.__getattribute__(field)[1]) == np.isnan(bad)
    np.testing.assert_array_equal(reading.position_mm, [0.0, 0.0, -195.0])  # the reset's reading


def test_a_non_finite_position_is_never_valid():
    reading = Reading(0.0, np.array([1.0, np.nan, -195.0]), np.zeros(4), np.zeros(4), np.zeros(2))
    assert not reading.valid and reading.position_mm is None and reading.position_rejected
    finite = Reading(0.0, np.array([1.0, 2.0, -195.0]), np.zeros(4), np.zeros(4), np.zeros(2))
    assert finite.valid and not finite.position_rejected


def test_a_non_finite_position_given_as_valid_stops_safely():
    plant = FaultyPlant({2: {"position_mm": np.array([np.inf, 0.0, -195.0])}})
    safe = SafePlant(plant)
    safe.reset()
    safe.step((1.0, 0.0))
    reading = safe.step((1.0, 0.0))
    assert safe.last_interventions == ["non_finite_stop"] and plant.resets == 2
    assert reading.valid and np.all(np.isfinite(reading.position_mm))


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("tendon_tension_n", np.full(3, 0.15)),
        ("tendon_tension_n", np.full(5, 0.15)),
        ("position_mm", np.zeros(2)),
    ],
)
def test_a_mis_shaped_reading_is_a_fault_that_stops_the_plant(field, value):
    plant = FaultyPlant({2: {field: value}})
    safe = SafePlant(plant)
    safe.reset()
    safe.step((1.0, 0.0))
    with pytest.raises(SensorFaultError, match=rf"{field} has shape \({len(value)},\).*stopped safely"):
        safe.step((1.0, 0.0))
    assert safe.interventions["sensor_fault_stop"] == 1 and plant.resets == 2


def test_the_layer_hands_a_safe_hold_to_the_twins_fast_hold():
    direct = MujocoTwin()
    direct.reset()
    expected = direct.hold((8.0, -3.0), 5.0)
    safe = safe_twin()
    safe.reset()
    held = safe.hold((8.0, -3.0), 5.0)
    assert held.time_s == expected.time_s  # 5 s: the analytic path, not 200 checked steps
    np.testing.assert_array_equal(held.position_mm, expected.position_mm)
    assert safe.interventions == {}


def test_a_rate_limited_hold_ramps_first_then_holds():
    plant = ScriptedPlant()
    plant.simulated_hold = True
    safe = SafePlant(plant, SafetyConfig(max_step_mm=1.0))
    safe.reset()
    reading = safe.hold((5.0, 0.0), 1.0)
    assert [float(s[0]) for s in plant.sent] == [1.0, 2.0, 3.0, 4.0, *[5.0] * 36]
    assert safe.interventions["rate_limited"] == 4 and reading.command_mm[0] == 5.0


def test_safe_plant_wraps_once():
    safe = safe_plant(ScriptedPlant())
    assert safe_plant(safe) is safe
    with pytest.raises(ValueError, match="already behind the safety layer"):
        safe_plant(safe, SafetyConfig(max_step_mm=1.0))
    with pytest.raises(TypeError):
        SafePlant(safe)


@pytest.fixture
def twin_commands_only_through_the_layer(monkeypatch):
    """Fail any step of a MujocoTwin that does not come through the safety layer. The one
    exception is the twin measuring its own workspace (``settled_positions_mm``), which the layer
    reads as the plant's limits when it is built."""
    from tdcr.plant import twin as twin_module

    inside: list[str] = []

    def tracked(function, name):
        def wrapper(*args, **kwargs):
            inside.append(name)
            try:
                return function(*args, **kwargs)
            finally:
                inside.pop()

        return wrapper

    monkeypatch.setattr(SafePlant, "_send", tracked(SafePlant._send, "layer"))
    monkeypatch.setattr(SafePlant, "reset", tracked(SafePlant.reset, "layer"))
    monkeypatch.setattr(
        twin_module, "settled_positions_mm", tracked(twin_module.settled_positions_mm, "workspace")
    )
    steps = {"layer": 0}
    raw_step = MujocoTwin.step

    def step(self, command):
        assert inside, "a MujocoTwin was commanded without the safety layer"
        steps[inside[0]] = steps.get(inside[0], 0) + 1
        return raw_step(self, command)

    monkeypatch.setattr(MujocoTwin, "step", step)
    return steps


def expected_safety() -> dict:
    return {**SafetyConfig().to_dict(), "tension_limit_n": 10.0}


def test_collection_sweeps_and_replays_command_the_twin_through_the_layer(
    twin_commands_only_through_the_layer, tmp_path
):
    from tdcr.plant.sweep import steady_state_sweep
    from tdcr.policies.robustness import open_loop_spread
    from tdcr.sysid.collect import collect_run
    from tdcr.sysid.excitation import ExcitationConfig
    from tdcr.sysid.recording import read_recording

    path = collect_run(MujocoTwin(), ExcitationConfig(), 40, tmp_path / "identification.parquet")
    assert read_recording(path).metadata["plant"]["safety"] == expected_safety()
    sweep = steady_state_sweep(MujocoTwin(), n_per_axis=2, settle_s=0.1, average_s=0.05)
    assert sweep.safety == expected_safety()
    runs = open_loop_spread(MujocoTwin(), np.full((5, 2), 2.0), np.zeros(2), repeats=2, settle_s=0.1)
    assert runs.paths_mm.shape == (2, 5, 3)
    assert twin_commands_only_through_the_layer["layer"] > 40 + 4 * 20 + 2 * 5


def test_the_fidelity_analyses_command_the_twin_through_the_layer(twin_commands_only_through_the_layer):
    from tdcr.plant import TwinConfig
    from tdcr.plant import characterise as ch

    config = TwinConfig()
    ch.static_map(config, n_levels=2)
    ch.cross_correlation(config, n_samples=50, max_lag=5)
    ch.step_response(config, duration_s=0.2)
    ch.hysteresis_loop(config, step_mm=4.0, hold_s=0.1)
    ch.creep_experiment(config, hold_s=4.0, resets=1)
    ch.dropout_statistics(config, n_samples=50)
    assert twin_commands_only_through_the_layer["layer"] > 0


def test_training_and_evaluation_plants_are_behind_the_layer(twin_commands_only_through_the_layer):
    from tdcr.policies.setup import RunSpec, assemble

    assembled = assemble(RunSpec(backend="plant", task="local", safety_max_step_mm=3.0))
    assert assembled.description["safety"] == {**expected_safety(), "max_step_mm": 3.0}
    assembled.env.reset(seed=0)
    assembled.env.step(np.ones(2))  # sent one step later (the thesis's synchronisation)
    info = assembled.env.step(np.ones(2))[4]
    assert info["safety_interventions"] == ["rate_limited"]
    np.testing.assert_array_equal(assembled.backend.plant._last, [3.0, 3.0])  # 3 mm sent, not 8


def test_a_safe_stop_ends_a_recording_and_keeps_its_rows(tmp_path):
    from tdcr.plant.safety import SafeStopError
    from tdcr.sysid.collect import collect_run
    from tdcr.sysid.excitation import ExcitationConfig, excitation_commands
    from tdcr.sysid.recording import read_recording

    excitation = ExcitationConfig(seed=3)
    commands = excitation_commands(excitation, 400, n_commands=2)
    first = int(np.argmax(np.abs(commands).max(axis=1) > 6.75))  # 0.15 + 0.2·|u| > 1.5 N
    assert first > 0
    plant = SafePlant(TensionPlant(), SafetyConfig(tension_limit_n=1.5))
    with pytest.raises(SafeStopError, match=rf"sample {first + 1}: .*tension_stop"):
        collect_run(plant, excitation, 400, tmp_path / "run.parquet")
    recording = read_recording(tmp_path / "run.parquet")
    assert not recording.metadata["complete"] and len(recording) == first + 1
    np.testing.assert_allclose(recording.commands_mm, commands[: first + 1])


# --- every reading checked, the reset's included ------------------------------------------
HEALTHY = {
    "position_mm": [0.0, 0.0, -195.0],
    "tendon_displacement_mm": [0.0] * 4,
    "tendon_tension_n": [0.15] * 4,
}


class ReadingsPlant(ScriptedPlant):
    """A plant that hands out the given raw readings (field dicts, as a driver would give them:
    lists, NaN, wrong lengths), resets and steps alike, then healthy ones."""

    def __init__(self, readings: list[dict]) -> None:
        super().__init__()
        self.readings = list(readings)
        self.handed_out: list[dict] = []

    def _next(self, command) -> Reading:
        self.handed_out.append(self.readings.pop(0) if self.readings else {})
        fields = {**HEALTHY, **self.handed_out[-1]}
        return Reading(self.steps * 0.025, command_mm=list(command), **fields)

    def reset(self) -> Reading:
        self.resets += 1
        return self._next([0.0, 0.0])

    def step(self, command) -> Reading:
        self.steps += 1
        return self._next(np.asarray(command, dtype=float))


@pytest.mark.parametrize(
    ("fault", "reason"),
    [
        ({"tendon_tension_n": [0.15, np.nan, 0.15, 0.15]}, "non_finite_stop"),
        ({"tendon_displacement_mm": [np.inf, 0.0, 0.0, 0.0]}, "non_finite_stop"),
        ({"tendon_tension_n": [0.15, 0.15, 12.0, 0.15]}, "tension_stop"),
        ({"tendon_tension_n": [-1e6, 0.15, 0.15, 0.15]}, "tension_stop"),
        ({"position_mm": [np.nan, 0.0, -195.0]}, "non_finite_stop"),
    ],
)
def test_an_unsafe_reset_reading_is_counted_and_the_reset_tried_again(fault, reason):
    plant = ReadingsPlant([fault])
    safe = SafePlant(plant)
    reading = safe.reset()
    assert safe.last_interventions == [reason] and safe.interventions[reason] == 1 and plant.resets == 2
    np.testing.assert_array_equal(reading.tendon_tension_n, [0.15] * 4)


def test_a_reset_that_stays_unsafe_is_a_sensor_fault():
    plant = ReadingsPlant([{"tendon_tension_n": [0.15, 0.15, 0.15, 11.0]}] * 2)
    with pytest.raises(SensorFaultError, match=r"reset reading was unsafe 2 times.*11\.0"):
        SafePlant(plant).reset()


def test_an_unsafe_reading_after_a_safe_stop_is_caught_too():
    over = {"tendon_tension_n": [11.0] * 4}
    plant = ReadingsPlant([{}, over, over])  # reset fine, step 1 over the limit, its reset too
    safe = SafePlant(plant)
    safe.reset()
    reading = safe.step((1.0, 0.0))
    assert safe.last_interventions == ["tension_stop", "tension_stop"] and plant.resets == 3
    np.testing.assert_array_equal(reading.tendon_tension_n, [0.15] * 4)


def test_a_mis_shaped_reset_reading_is_counted():
    plant = ReadingsPlant([{"tendon_tension_n": [0.15] * 3}])
    safe = SafePlant(plant)
    with pytest.raises(SensorFaultError, match=r"tendon_tension_n has shape \(3,\).*stopped safely"):
        safe.reset()
    assert safe.interventions["sensor_fault_stop"] == 1 and plant.resets == 2


def test_a_plant_that_gives_lists_is_read_as_arrays():
    safe = SafePlant(ReadingsPlant([]))
    for reading in (safe.reset(), safe.step([1.0, 0.0])):
        for value in (reading.position_mm, reading.tendon_tension_n, reading.command_mm):
            assert isinstance(value, np.ndarray) and value.dtype == float
    assert safe.interventions == {}


def test_a_reading_of_words_is_a_sensor_fault():
    with pytest.raises(SensorFaultError, match="tendon_tension_n is not numbers"):
        Reading(0.0, None, [0.0] * 4, ["high", 0, 0, 0], [0.0, 0.0])
    with pytest.raises(SensorFaultError, match="time_s is not a number"):
        Reading("noon", None, [0.0] * 4, [0.15] * 4, [0.0, 0.0])


def test_min_tension_must_be_at_most_zero():
    with pytest.raises(ValueError, match="min_tension_n must be a finite number <= 0"):
        SafetyConfig(min_tension_n=0.5)


numbers = st.one_of(st.floats(-20.0, 20.0), st.sampled_from([np.nan, np.inf, -np.inf, -1e6, 1e6, 10.5, -1.5]))
raw_readings = st.fixed_dictionaries(
    {},
    optional={
        "tendon_tension_n": st.lists(numbers, min_size=3, max_size=5),
        "tendon_displacement_mm": st.lists(numbers, min_size=4, max_size=4),
        "position_mm": st.one_of(st.none(), st.lists(numbers, min_size=2, max_size=3)),
    },
)


def is_safe(reading: Reading, config: SafetyConfig, limit_n: float) -> bool:
    tension, displacement = reading.tendon_tension_n, reading.tendon_displacement_mm
    finite = np.all(np.isfinite(tension)) and np.all(np.isfinite(displacement))
    position = reading.position_mm is None or np.all(np.isfinite(reading.position_mm))
    in_range = np.all(tension <= limit_n) and np.all(tension >= config.min_tension_n)
    return bool(finite and position and in_range and tension.shape == (4,) and displacement.shape == (4,))


def raw_is_safe(raw: dict, config: SafetyConfig, limit_n: float) -> bool:
    fields = {**HEALTHY, **raw}
    try:
        reading = Reading(0.0, command_mm=[0.0, 0.0], **fields)
    except SensorFaultError:
        return False
    return is_safe(reading, config, limit_n) and not reading.position_rejected


@settings(max_examples=300, deadline=None)
@given(st.lists(raw_readings, min_size=1, max_size=12))
def test_no_unsafe_reading_passes_the_layer_reset_or_step(readings):
    """Whatever the plant reads, at reset or at a step: the caller gets a safe reading, or a
    :class:`SensorFaultError`, and every unsafe reading the plant gave is counted as a stop.
    (A sensor fault's own tension reset is the one reading not looked at: the same sensor gave
    it, and the fault is raised anyway, so each fault accounts for at most two readings.)"""
    plant = ReadingsPlant(readings)
    safe = SafePlant(plant)
    config, limit_n = safe.config, plant.limits.tension_limit_n
    calls = [safe.reset] + [lambda: safe.step((1.0, 0.0))] * (len(readings) + 2)
    for call in calls:
        try:
            reading = call()
        except SensorFaultError:
            continue
        assert is_safe(reading, config, limit_n), reading
    unsafe = sum(not raw_is_safe(raw, config, limit_n) for raw in plant.handed_out)
    assert safe.stops + safe.interventions["sensor_fault_stop"] >= unsafe
