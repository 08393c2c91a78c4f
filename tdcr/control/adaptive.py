"""Adaptive MPC: the NARX model refitted on the closed-loop data as it arrives.

Offset-free MPC (:mod:`tdcr.control.mpc`) removes a constant bias between model and plant,
not a changed dynamics (a payload, a softer tendon). :class:`AdaptiveMpc` wraps an
:class:`~tdcr.control.mpc.MpcController` and, every ``refit_every`` steps once it has a
``window`` of continuous closed-loop samples, refits the model on them
(:func:`tdcr.sysid.refine.refine_arrays`: LM from the current weights with a prior centred on
them) in a background worker process, so that the 25 ms step never waits for a fit. The
window's last ``held_out`` fraction is left out of the fit; **the guard** keeps the old model
unless the refitted one free-runs those recent samples closer (:func:`tdcr.sysid.refine.held_out_rmse`).

A refit submitted at step k is applied at the first step from ``k + apply_after`` at which it
has finished: on a machine that keeps up (a refit of 1,600 samples takes well under the
default 5 s), the swaps happen at fixed steps and a run is as reproducible as MPC's own;
a refit that is not ready by then is counted (``late``) and applied when it is. With
``background=False`` the refit runs in the calling thread at the step it is due (tests,
and a deterministic replay).
"""

from __future__ import annotations

from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import asdict, dataclass, field

import numpy as np

from tdcr.control.mpc import MpcController
from tdcr.sysid.narx import NarxModel


@dataclass(frozen=True)
class AdaptationConfig:
    """When and how adaptive MPC refits its model (samples are control steps, 25 ms)."""

    window: int = 1_600
    """Closed-loop samples a refit uses (40 s), the most recent ones."""
    refit_every: int = 400
    """Samples between two refits (10 s)."""
    apply_after: int = 200
    """Samples from submitting a refit to using it (5 s; :mod:`tdcr.control.adaptive`)."""
    epochs: int = 5
    """LM epochs of a refit."""
    prior_weight: float = 100.0
    """λ of the prior centred on the current weights (normalised units; 0: plain LM). On the
    built-in twin λ = 1 let closed-loop data (little excitation, under feedback) pull models
    the guard accepted 27–66 mm off the local goal; with 100, one change of four still cost
    14.6 mm for a while (docs/mpc.md, adaptive MPC)."""
    held_out: float = 0.25
    """Fraction of the window, its most recent samples, the guard compares the models on."""
    background: bool = True
    """Refit in a worker process (True) or in the calling thread when due (False)."""

    def __post_init__(self) -> None:
        if self.window < 100 or self.refit_every < 1 or self.apply_after < 0 or self.epochs < 1:
            raise ValueError("window >= 100, refit_every >= 1, apply_after >= 0 and epochs >= 1 samples")
        if not 0 < self.held_out < 0.5 or self.prior_weight < 0:
            raise ValueError("held_out must lie in (0, 0.5) and prior_weight be >= 0")

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class AdaptationStats:
    """What the refits did: one record per refit (step submitted, step applied, the guard's
    held-out errors of the old and the new model, accepted or not)."""

    refits: list[dict] = field(default_factory=list)
    late: int = 0
    """Refits not finished when due (applied later)."""

    def summary(self) -> dict:
        accepted = [r for r in self.refits if r["accepted"]]
        return {
            "refits": len(self.refits),
            "accepted": len(accepted),
            "late": self.late,
            "history": self.refits,
        }


def refit(job: tuple[NarxModel, np.ndarray, np.ndarray, AdaptationConfig]) -> tuple[NarxModel, dict]:
    """Refit ``model`` on the window's first part and judge it on the rest: the refitted model
    if the guard accepts it (else the old one), with the guard's figures."""
    from tdcr.sysid.refine import held_out_rmse, refine_arrays

    model, commands, outputs, config = job
    split = len(commands) - max(int(config.held_out * len(commands)), 3 * model.structure.max_delay)
    candidate = refine_arrays(model, commands[:split], outputs[:split], config.epochs, config.prior_weight)
    old = held_out_rmse(model, commands[split:], outputs[split:])
    new = held_out_rmse(candidate, commands[split:], outputs[split:])
    accepted = new < old
    return (candidate if accepted else model), {"old_rmse": old, "new_rmse": new, "accepted": accepted}


class AdaptiveMpc:
    """An MPC controller whose model is refitted on its own closed loop (module docstring).

    A policy (observation → action) like the controller it wraps, for one environment.
    """

    def __init__(self, controller: MpcController, config: AdaptationConfig | None = None) -> None:
        self.controller = controller
        self.config = config or AdaptationConfig()
        self.stats = AdaptationStats()
        self._commands: list[np.ndarray] = []
        self._positions: list[np.ndarray] = []
        self._last: np.ndarray | None = None
        self._step = 0
        self._pending: tuple[Future, int, int] | None = None  # (future, submitted, due)
        self._pool = ProcessPoolExecutor(max_workers=1) if self.config.background else None

    @property
    def model(self) -> NarxModel:
        """The model MPC predicts with now."""
        return self.controller.model

    def __call__(self, observation: np.ndarray) -> np.ndarray:
        observation = np.asarray(observation, dtype=np.float32)
        self._record(observation)
        self._collect_refit()
        if self._pending is None and self._due():
            self._submit()
        self._step += 1
        return self.controller(observation)

    def reset(self) -> None:
        """Forget the controller's warm start; the window breaks (its data are not contiguous)."""
        self.controller.reset()
        self._commands, self._positions, self._last = [], [], None

    def close(self) -> None:
        """Stop the worker (a refit still running is dropped)."""
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None

    # --- internals ------------------------------------------------------------------------------
    def _record(self, observation: np.ndarray) -> None:
        """Append the sample the observation completes: the previous reading and the command
        sent after it (decided ``action_delay_steps`` frames before it was sent); a break in
        the history (not the last observation shifted by one frame) starts the window again."""
        controller, layout = self.controller, self.controller.layout
        frames = observation.reshape(-1, layout.size)  # newest first
        continues = self._last is not None and np.array_equal(frames[1:], self._last[:-1])
        if not continues:
            self._commands, self._positions = [], []
        else:
            sent = frames[controller.config.action_delay_steps, layout.action] * controller.limit_mm
            self._commands.append(sent.astype(float))
            self._positions.append(controller.workspace.to_mm(frames[1, layout.positions].astype(float)))
            del self._commands[: -self.config.window], self._positions[: -self.config.window]
        self._last = frames

    def _due(self) -> bool:
        filled = len(self._commands) >= self.config.window
        last = self.stats.refits[-1]["submitted"] if self.stats.refits else -self.config.refit_every
        return filled and self._step - last >= self.config.refit_every

    def _submit(self) -> None:
        job = (self.model, np.array(self._commands), np.array(self._positions), self.config)
        due = self._step + self.config.apply_after
        if self._pool is None:
            future: Future = Future()
            future.set_result(refit(job))
        else:
            future = self._pool.submit(refit, job)
        self._pending = (future, self._step, due)

    def _collect_refit(self) -> None:
        if self._pending is None:
            return
        future, submitted, due = self._pending
        if self._step < due:
            return
        if not future.done():
            if self._step == due:
                self.stats.late += 1
            return
        model, guard = future.result()
        self.stats.refits.append({"submitted": submitted, "applied": self._step, **guard})
        if guard["accepted"]:
            self.controller.use_model(model)
        self._pending = None
