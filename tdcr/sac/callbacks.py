"""SB3 callbacks of a training run: evaluation on a schedule (with the best policy kept) and a
progress bar; the run state they share."""

from __future__ import annotations

import csv
import io
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from tqdm import tqdm

from tdcr.envs.evaluation import Policy
from tdcr.envs.tasks import EPISODE_STEPS
from tdcr.errors import TdcrError, is_finite_number, is_integer
from tdcr.io import write_text_atomic

Evaluator = Callable[[Policy], dict[str, float]]
"""Deterministic policy → metrics; must include ``score_mm`` (mm, lower is better) and ``return``
(the sum of rewards, higher is better: it selects the best policy, :func:`best_evaluation`)."""


@dataclass
class TrainState:
    """What a run has done so far (saved in checkpoints and at the end)."""

    evaluations: list[dict[str, Any]] = field(default_factory=list)
    wall_seconds: float = 0.0


def valid_evaluations(evaluations: Any) -> bool:
    """Whether ``evaluations`` (read back from a file) is a list of evaluations: objects with
    an integer ``step`` and a finite ``score_mm`` and ``return``, which the best-policy
    choice and the studies use."""
    return isinstance(evaluations, list) and all(
        isinstance(e, dict)
        and is_integer(e.get("step"))
        and is_finite_number(e.get("score_mm"))
        and is_finite_number(e.get("return"))
        for e in evaluations
    )


def best_evaluation(evaluations: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The evaluation with the highest ``return`` (the earliest of equals), with its ``index``
    in the run: the thesis's best rollout ("the highest return on the validation trajectory",
    figs. 4.11, 4.12, 4.16). None before the first evaluation."""
    if not evaluations:
        return None
    index = max(range(len(evaluations)), key=lambda k: (evaluations[k]["return"], -k))
    return {"index": index, **evaluations[index]}


def write_evaluations_csv(path: Path, evaluations: list[dict[str, Any]]) -> None:
    """``path`` holding exactly ``evaluations`` (no file when there are none), written
    atomically. A run starts from its state's evaluations: a resumed run drops the rows an
    interrupted one wrote after its last checkpoint (they are evaluated again), a restarted
    one the rows of its first attempt."""
    if not evaluations:
        path.unlink(missing_ok=True)
        return
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=list(evaluations[0]))
    writer.writeheader()
    writer.writerows(evaluations)
    write_text_atomic(path, text.getvalue())


class EvaluationCallback(BaseCallback):
    """Evaluate the deterministic policy at the scheduled step counts; log CSV + TensorBoard.

    ``on_best`` (optional) is called with :func:`best_evaluation` whenever an evaluation's
    return beats every earlier one of the run (a resumed run's earlier ones included), so the
    policy at that moment can be kept (:data:`tdcr.sac.learner.BEST_POLICY`).
    """

    def __init__(
        self,
        evaluator: Evaluator,
        policy: Policy,
        schedule: list[int],
        state: TrainState,
        csv_path: Path,
        reset_after: bool = True,
        on_best: Callable[[dict[str, Any]], None] | None = None,
    ) -> None:
        super().__init__()
        self.evaluator, self.policy, self.state, self.csv_path = evaluator, policy, state, csv_path
        done = {e["step"] for e in state.evaluations}
        self.pending = [s for s in schedule if s not in done]
        self.reset_after = reset_after
        self.on_best = on_best
        write_evaluations_csv(csv_path, state.evaluations)

    def evaluate_now(self) -> dict[str, Any]:
        metrics = {"step": int(self.num_timesteps), **self.evaluator(self.policy)}
        self.state.evaluations.append(metrics)
        best = best_evaluation(self.state.evaluations)
        if self.on_best is not None and best["index"] == len(self.state.evaluations) - 1:
            self.on_best(best)
        for key, value in metrics.items():
            if key != "step":
                self.logger.record(f"eval/{key}", value)
        self.logger.dump(self.num_timesteps)
        new = not self.csv_path.exists()
        with self.csv_path.open("a", newline="") as stream:
            writer = csv.DictWriter(stream, fieldnames=list(metrics))
            if new:
                writer.writeheader()
            writer.writerow(metrics)
        if self.reset_after:
            # The evaluation may have moved the (shared) plant: start the next episode afresh.
            self.model._last_obs = self.training_env.reset()
        return metrics

    def _on_step(self) -> bool:
        while self.pending and self.num_timesteps >= self.pending[0]:
            self.pending.pop(0)
            self.evaluate_now()
        return True


class ProgressCallback(BaseCallback):
    """A progress bar over environment steps with the latest evaluation score."""

    def __init__(self, total: int, state: TrainState, enabled: bool) -> None:
        super().__init__()
        self.total, self.state, self.enabled = total, state, enabled
        self.bar: tqdm | None = None

    def _on_training_start(self) -> None:
        self.bar = tqdm(
            total=self.total,
            initial=int(self.num_timesteps),
            desc="SAC",
            unit="step",
            disable=not self.enabled,
            mininterval=1.0,
        )

    def _on_step(self) -> bool:
        assert self.bar is not None
        self.bar.update(1)
        if self.state.evaluations:
            self.bar.set_postfix_str(f"eval {self.state.evaluations[-1]['score_mm']:.2f} mm", refresh=False)
        return True

    def _on_training_end(self) -> None:
        if self.bar is not None:
            self.bar.close()


def evaluation_schedule(
    total_steps: int, n_evaluations: int, episode_steps: int = EPISODE_STEPS, early: float = 2.0
) -> list[int]:
    """``n_evaluations`` step counts from 0 (the initial policy) to ``total_steps``.

    Evaluation k of n sits at total·(k/(n−1))^early rounded to an episode end; ``early = 1``
    spaces them evenly, 2 (default) puts half of them in the first quarter (the thesis
    recommends evaluating often early). Duplicates after rounding are dropped, so short
    runs may get fewer.
    """
    if n_evaluations < 2:
        raise TdcrError(f"n_evaluations must be >= 2 (the start and the end). Got {n_evaluations}")
    fractions = (np.arange(n_evaluations) / (n_evaluations - 1)) ** early
    steps = np.round(fractions * total_steps / episode_steps) * episode_steps
    return sorted({int(min(s, total_steps)) for s in steps} | {int(total_steps)})


def checked_evaluation_schedule(
    total_steps: int, n_evaluations: int, early: float, episode_steps: int = EPISODE_STEPS
) -> list[int]:
    """:func:`evaluation_schedule` for a count the user asked for: refused, naming the most
    this run can hold, when evaluations would fall on the same episode end and be dropped."""
    schedule = evaluation_schedule(total_steps, n_evaluations, episode_steps, early)
    if len(schedule) < n_evaluations:
        most = max(
            n
            for n in range(2, n_evaluations)
            if len(evaluation_schedule(total_steps, n, episode_steps, early)) == n
        )
        raise TdcrError(
            f"--evaluations {n_evaluations} at {total_steps} steps gives only {len(schedule)} distinct "
            f"evaluations (each falls on an episode end, every {episode_steps} steps, spaced by "
            f"--eval-early {early:g}): ask for at most {most}, or train longer"
        )
    return schedule
