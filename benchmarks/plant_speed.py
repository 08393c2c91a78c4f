"""Speed of the twin: control steps/s and real-time factor, default vs cheaper variants.

Each variant is driven by the same random square wave (the thesis's excitation) and
compared with the default 20-segment twin, measured in the same run:
  * speed: control steps per second (best of --repeats), real-time factor (× 40 Hz), ratio;
  * static accuracy: max distance (mm) between settled tip positions on a 3×3 grid of commands
    (``--grid``: points per axis, from -8 to 8 mm);
  * dynamic accuracy: RMS and max distance (mm) between the tip trajectories;
and the wall time of a one-hour ``hold`` on the default twin (creep advanced analytically),
and the speed of the two-section example (``examples/two_section.json``: four motors, 8
tendons through the proximal spacers, a joint sensor) driven by a four-wide square wave,
as a ratio to the default measured in the same run.

    python benchmarks/plant_speed.py [--json] [--steps 2000] [--repeats 3] [--grid 3]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from tdcr.plant import MujocoTwin, TwinConfig, twin_channels
from tdcr.plant.characterise import ramp_and_settle_mm
from tdcr.plant.safety import safe_twin
from tdcr.plant.signals import random_square_wave

TWO_SECTIONS = Path(__file__).resolve().parents[1] / "examples" / "two_section.json"

VARIANTS = {
    "default (20 segments, 2.5 ms)": {},
    "20 segments, 1.25 ms (finer)": {"physics_timestep_s": 0.00125},
    "20 segments, 5 ms": {"physics_timestep_s": 0.005},
    "10 segments, 2.5 ms": {"n_segments": 10},
    "10 segments, 5 ms": {"n_segments": 10, "physics_timestep_s": 0.005},
}


def drive(config: TwinConfig, commands: np.ndarray) -> tuple[float, np.ndarray]:
    """Steps/s and true tip trajectory for ``commands`` from a reset."""
    twin = MujocoTwin(config)
    twin.reset()
    positions = np.empty((len(commands), twin.channels.goal_width))
    started = time.perf_counter()
    for k, command in enumerate(commands):
        twin.step(command)
        positions[k] = twin.tip_position_mm()
    return len(commands) / (time.perf_counter() - started), positions


def static_positions(config: TwinConfig, grid: int = 3) -> np.ndarray:
    """True settled tip positions (mm) on the ``grid`` × ``grid`` commands from -8 to 8 mm, each
    ramped to from a reset through the safety layer (as the fidelity report settles,
    ``tdcr.plant.characterise``)."""
    points = []
    levels = np.linspace(-8.0, 8.0, grid)
    for a in levels:
        for b in levels:
            plant = safe_twin(config)
            plant.reset()
            points.append(ramp_and_settle_mm(plant, np.array([a, b])))
    return np.array(points)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--steps", type=int, default=2000, help="control steps per timing run")
    parser.add_argument("--repeats", type=int, default=3, help="timing runs per variant (best is kept)")
    parser.add_argument("--grid", type=int, default=3, help="static accuracy: commands per axis")
    args = parser.parse_args()

    commands = random_square_wave(np.random.default_rng(0), args.steps)
    base = TwinConfig()
    results = {}
    reference_path = reference_static = None
    for name, overrides in VARIANTS.items():
        config = dataclasses.replace(base, **overrides)
        runs = [drive(config, commands) for _ in range(args.repeats)]
        speed = max(rate for rate, _ in runs)
        path = runs[0][1]
        static = static_positions(config, args.grid)
        if reference_path is None:
            reference_path, reference_static = path, static
        distance = np.linalg.norm(path - reference_path, axis=1)
        results[name] = {
            "steps_per_s": speed,
            "real_time_factor": speed * config.control_period_s,
            "static_max_diff_mm": float(np.linalg.norm(static - reference_static, axis=1).max()),
            "dynamic_rms_diff_mm": float(np.sqrt(np.mean(distance**2))),
            "dynamic_max_diff_mm": float(distance.max()),
        }
    twin = MujocoTwin(base)
    twin.reset()
    started = time.perf_counter()
    twin.hold((8.0, 0.0), 3600.0)
    hold_seconds = time.perf_counter() - started
    default_speed = next(iter(results.values()))["steps_per_s"]
    for entry in results.values():
        entry["speed_ratio_vs_default"] = entry["steps_per_s"] / default_speed
    two = TwinConfig.load(TWO_SECTIONS)
    wide = random_square_wave(np.random.default_rng(0), args.steps, width=twin_channels(two).n_commands)
    two_speed = max(drive(two, wide)[0] for _ in range(args.repeats))
    two_sections = {"steps_per_s": two_speed, "speed_ratio_vs_default": two_speed / default_speed}
    if args.json:
        print(json.dumps({"variants": results, "hold_1h_wall_s": hold_seconds, "two_sections": two_sections}))
        return
    header = [("steps/s", 9), ("RTF", 7), ("ratio", 7)]
    header += [("static mm", 11), ("dyn RMS mm", 12), ("dyn max mm", 12)]
    print(f"{'variant':<32}" + "".join(f"{title:>{width}}" for title, width in header))
    for name, entry in results.items():
        print(
            f"{name:<32}{entry['steps_per_s']:>9.0f}{entry['real_time_factor']:>7.1f}"
            f"{entry['speed_ratio_vs_default']:>7.2f}{entry['static_max_diff_mm']:>11.2f}"
            f"{entry['dynamic_rms_diff_mm']:>12.2f}{entry['dynamic_max_diff_mm']:>12.2f}"
        )

    print(f"one-hour hold on the default twin: {hold_seconds:.2f} s of wall time")
    ratio = two_sections["speed_ratio_vs_default"]
    print(f"two-section example: {two_speed:.0f} steps/s, {ratio:.2f} × the default")


if __name__ == "__main__":
    main()
