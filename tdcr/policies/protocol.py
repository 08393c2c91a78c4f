"""A controller on the evaluation protocol: the one definition every stage's number comes from.

"The controller's error on the plant" means: the run of :class:`~tdcr.policies.setup.RunSpec`
assembled (:func:`~tdcr.policies.setup.assemble`: the backend behind the safety layer, the
grid settled on that backend), the 12 evaluation goals of that backend's own grid, the
reference built from them and from the backend's own neutral pose, and, where the dynamics
can forget (the twin), the dynamics returned to their initial state before each reference, so
that a number does not depend on what ran before it. The ``mpc`` stage, the sim expert's
zero-shot runs, the cloned student's runs and ``tdcr evaluate`` all go through here, so the
same policy file on the same twin scores the same in each of them (tested).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from tdcr.envs import Backend, PlantBackend
from tdcr.envs.evaluation import Policy, Reference, Rollout, global_reference, plot_rollout, rollout
from tdcr.policies.setup import Assembled, RunSpec, assemble

REFERENCES: tuple[Reference, ...] = ("step", "skew")
RESTORE_SEED = 0
"""Seed of the twin's tracker when the dynamics are restored before a reference."""


class TimedPolicy:
    """A policy that records its compute time per call (s)."""

    def __init__(self, policy: Policy) -> None:
        self.policy, self.seconds = policy, []

    def __call__(self, observation):
        started = time.perf_counter()
        action = self.policy(observation)
        self.seconds.append(time.perf_counter() - started)
        return action

    def summary(self) -> dict:
        times = np.asarray(self.seconds) * 1e3
        return {
            "compute_median_ms": float(np.median(times)),
            "compute_p99_ms": float(np.percentile(times, 99)),
        }


def protocol_reference(assembled: Assembled, kind: Reference) -> np.ndarray:
    """The ``kind`` reference of an assembled global or track run: its backend's 12 evaluation
    goals, the skew-sine one starting from the backend's neutral pose."""
    description = assembled.description
    return global_reference(
        kind, np.array(description["evaluation_goals_mm"]), np.array(description["neutral_mm"])
    )


def run_on_protocol(policy: Policy, assembled: Assembled, reference_mm: np.ndarray) -> Rollout:
    """``policy`` closed loop on ``reference_mm``, the dynamics first restored where they can be."""
    assembled.backend.restore_initial_state(RESTORE_SEED)
    return rollout(policy, assembled.backend, reference_mm, assembled.reward_weights)


def _entry(result: Rollout, policy: TimedPolicy, backend: Backend, realtime: bool) -> dict:
    entry = {**result.metrics(), **policy.summary()}
    if hasattr(policy.policy, "stats"):
        entry.update(policy.policy.stats.summary())
    entry["max_rate_mm"] = float(np.abs(np.diff(result.actions, axis=0)).max() * backend.tendon_limit_mm)
    entry["max_command_mm"] = float(np.abs(result.actions).max() * backend.tendon_limit_mm)
    if isinstance(backend, PlantBackend):
        entry["deadline_misses"] = backend.deadline_misses if realtime else None
        entry["safety_interventions"] = dict(backend.plant.interventions)
    return entry


def _save(result: Rollout, out: Path, stem: str, title: str) -> str:
    out.mkdir(parents=True, exist_ok=True)
    np.savez(
        out / f"{stem}.npz",
        reference_mm=result.reference_mm,
        positions_mm=result.positions_mm,
        actions=result.actions,
    )
    return str(plot_rollout(result, out / f"{stem}.png", title))


def protocol_rollouts(
    make_policy: Callable[[Backend], Policy],
    spec: RunSpec,
    title: str,
    out: Path | None = None,
    stem: Callable[[str], str] | None = None,
    realtime: bool = False,
    references: tuple[Reference, ...] = REFERENCES,
) -> dict:
    """Any policy (made per reference for the backend) on the evaluation protocol of ``spec``
    (a global task): per reference its metrics, compute per step, and on the plant the deadline
    misses (``realtime``: paced at 40 Hz) and the safety layer's interventions. With ``out``,
    a plot and the rollout go to ``out/<stem(reference)>.{png,npz}`` (default stem:
    ``<backend>_<reference>``)."""
    assembled = assemble(spec)
    backend = assembled.backend
    name_of = stem or (lambda reference: f"{spec.backend}_{reference}")
    results: dict = {}
    for kind in references:
        policy = TimedPolicy(make_policy(backend))
        if isinstance(backend, PlantBackend):
            backend.realtime = realtime
            backend.deadline_misses = 0
            backend.plant.interventions.clear()
        result = run_on_protocol(policy, assembled, protocol_reference(assembled, kind))
        entry = _entry(result, policy, backend, realtime)
        if out is not None:
            entry["plot"] = _save(result, Path(out), name_of(kind), f"{title} on the {spec.backend} ({kind})")
        results[kind] = entry
    return results
