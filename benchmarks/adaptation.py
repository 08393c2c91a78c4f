"""MPC on a model identified before the twin changed, frozen and adaptive, after each change.

Each run is one continuing closed loop on the twin (through the safety layer), in slots of
200 steps (5 s): the local task's goal and the neutral pose in turn. After ``--before``
slots, one scheduled event (:mod:`tdcr.plant.events`) changes the twin; ``--after`` slots
follow. Per arm (``mpc``: the controller of ``--model`` as it is; ``adaptive``: the same
controller refitting its model on the closed loop, :mod:`tdcr.control.adaptive`, at each
``--prior`` λ) the script prints, for the goal slots, the steady-state error (last 1 s of the
slot, the local task's score), the largest after the change, the largest steady-state
command after it (a fraction of the tendon limit: 1 is a goal out of the tendons' reach,
which no controller reaches), the first closed-loop step
after the change from which every goal slot stays ≤ 1 mm, the solve-time p99, the refits
and the safety interventions, and the machine. Per change it also prints the reach floor: the
closest a held command brings the changed twin's tip to the goal (Nelder–Mead over the
commands from the best points of a ``--reach-grid`` grid, ``--reach-evaluations`` holds per
start, each ``--reach-settle-s`` from a tension reset of a fresh twin with the change already
made, its tip averaged over the last 2 s): about
the steady-state error under which no controller gets (the closed loop approaches the goal
along another path, so stiction and hysteresis can leave it a little off this).

    python benchmarks/adaptation.py --model runs/sysid/model.npz [--events all]
        [--prior 1,100] [--seeds 1] [--before 6] [--after 24] [--horizon 20] [--iterations 3]
        [--reach-evaluations 40] [--reach-grid 7] [--reach-settle-s 20]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from tdcr.control import MpcConfig
from tdcr.control.adaptive import AdaptationConfig, AdaptiveMpc
from tdcr.envs.evaluation import STEPS_PER_GOAL, rollout
from tdcr.plant import TwinConfig
from tdcr.plant.events import TwinEvent
from tdcr.plant.reach import reach_floor
from tdcr.policies.mpc import controller_for
from tdcr.policies.setup import RunSpec, assemble
from tdcr.sysid.narx import NarxModel

EVENTS = {
    "tip_payload": ("tip_payload", 0.006, ""),
    "tendon_slack": ("tendon_slack", 2.0, "A"),
    "tendon_stiffness": ("tendon_stiffness", 0.5, "A"),
    "bent_hold": ("bent_hold", 3600.0, ""),
}
"""The changes: 6 g at the tip, 2 mm of slack in tendon A, tendon A half as stiff, an hour at (8, 0) mm."""
SETTLED_MM = 1.0
"""Issue 28's target: back to ≤ 1 mm."""


def change(name: str, at_s: float) -> TwinEvent:
    """The event ``name`` (a key of :data:`EVENTS`, or ``key=value`` for another size) at ``at_s``."""
    key, _, size = name.partition("=")
    kind, value, tendon = EVENTS[key]
    value = float(size) if size else value
    return TwinEvent(at_s, kind, value, tendon, (8.0, 0.0) if kind == "bent_hold" else ())


def closed_loop_start(twin: TwinConfig) -> tuple[np.ndarray, np.ndarray, float]:
    """The local goal, the neutral tip and the twin's clock at the first closed-loop step of a
    run of ``twin`` (a probe run: the same assembly and reset, nothing scheduled)."""
    probe = assemble(RunSpec(backend="plant", twin_config=replace(twin, events=()).to_dict(), task="local"))
    goal = np.array(probe.description["goal_mm"])
    neutral = probe.backend.reset(None).position_mm[: len(goal)]
    return goal, neutral, probe.backend.plant.plant.time_s


def changed_reach_floor(name: str, goal: np.ndarray, args: argparse.Namespace) -> dict:
    """The reach floor (:func:`tdcr.plant.reach.reach_floor`) of ``goal`` on the twin with the
    change ``name`` already made: holds of ``--reach-settle-s`` averaged over their last 2 s."""
    twin = TwinConfig(events=(change(name, 0.0),))
    return reach_floor(twin, goal, args.reach_settle_s, 2.0, args.reach_grid, args.reach_evaluations)


def run_arm(model: NarxModel, twin: TwinConfig, arm: str, reference: np.ndarray, args) -> dict:
    """One closed loop of ``arm`` (``mpc`` or ``adaptive-<λ>``) on ``twin``: its figures."""
    spec = RunSpec(backend="plant", twin_config=twin.to_dict(), task="local", safety_max_step_mm=2.0)
    assembled = assemble(spec)
    slots = args.before + args.after
    controller = controller_for(
        model, assembled.backend, MpcConfig(horizon=args.horizon, iterations=args.iterations)
    )
    policy = controller
    if arm != "mpc":
        policy = AdaptiveMpc(controller, AdaptationConfig(prior_weight=float(arm.split("-", 1)[1])))
    started = time.perf_counter()
    result = rollout(policy, assembled.backend, reference, assembled.reward_weights)
    errors = result.errors_mm.reshape(slots, STEPS_PER_GOAL)[:, -40:].mean(axis=1)
    commands = np.abs(result.actions).reshape(slots, STEPS_PER_GOAL, -1)[:, -40:].max(axis=(1, 2))
    goal_slots = list(range(0, slots, 2))
    after = [k for k in goal_slots if k >= args.before]
    settled = next(
        (k for k in after if all(errors[j] <= SETTLED_MM for j in after if j >= k)), None
    )  # the first goal slot from which every later one is settled
    figures = {
        "goal_slot_errors_mm": [round(float(errors[k]), 3) for k in goal_slots],
        "before_max_mm": float(max(errors[k] for k in goal_slots if k < args.before)),
        "after_max_mm": float(max(errors[k] for k in after)),
        "after_command_max": float(max(commands[k] for k in after)),
        "settled_from_step": None if settled is None else (settled - args.before) * STEPS_PER_GOAL,
        "solve_p99_ms": float(np.percentile(controller.stats.solve_s, 99) * 1e3),
        "safety_interventions": dict(assembled.backend.plant.interventions),
        "wall_s": time.perf_counter() - started,
    }
    if arm != "mpc":
        figures["refits"] = {k: v for k, v in policy.stats.summary().items() if k != "history"}
        policy.close()
    return figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, required=True)
    parser.add_argument(
        "--events",
        default="all",
        help=f"comma-separated, of {list(EVENTS)} (NAME=SIZE for another size), or all",
    )
    parser.add_argument("--prior", default="1,100", help="λ of each adaptive arm")
    parser.add_argument("--seeds", type=int, default=1, help="twin seeds (its tracker noise)")
    parser.add_argument("--before", type=int, default=6, help="slots of 5 s before the change")
    parser.add_argument("--after", type=int, default=24, help="slots of 5 s after it")
    parser.add_argument("--horizon", type=int, default=20)
    parser.add_argument("--iterations", type=int, default=3)
    parser.add_argument(
        "--reach-evaluations", type=int, default=40, help="holds of each reach floor's search"
    )
    parser.add_argument("--reach-grid", type=int, default=7, help="grid points per motor of its starts")
    parser.add_argument("--reach-settle-s", type=float, default=20.0, help="each of its holds (s)")
    args = parser.parse_args()
    model = NarxModel.load(args.model)
    names = list(EVENTS) if args.events == "all" else args.events.split(",")
    arms = ["mpc", *(f"adaptive-{prior}" for prior in args.prior.split(",") if prior)]
    goal, neutral, start_s = closed_loop_start(TwinConfig())
    slots = args.before + args.after
    reference = np.repeat(
        np.array([goal if k % 2 == 0 else neutral for k in range(slots)]), STEPS_PER_GOAL, 0
    )
    at_s = start_s + args.before * STEPS_PER_GOAL / TwinConfig().control_rate_hz  # the first slot after
    runs = [(name, arm, seed) for name in names for arm in arms for seed in range(args.seeds)]
    results: dict = {}
    for number, (name, arm, seed) in enumerate(runs, start=1):
        twin = TwinConfig(seed=seed, events=(change(name, at_s),))
        figures = run_arm(model, twin, arm, reference, args)
        results.setdefault(name, {}).setdefault(arm, []).append(figures)
        print(f"[{number}/{len(runs)}] {name} {arm} seed {seed}: {figures['wall_s']:.0f} s", file=sys.stderr)
    machine = {
        "cpu": platform.processor() or platform.machine(),
        "cores": os.cpu_count(),
        "load": os.getloadavg(),
    }
    print(
        json.dumps(
            {
                "model": str(args.model),
                "goal_mm": goal.tolist(),
                "change_at_s": at_s,
                "changes": {name: change(name, at_s).to_dict() for name in names},
                "reach": {name: changed_reach_floor(name, goal, args) for name in names},
                "machine": machine,
                "events": results,
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
