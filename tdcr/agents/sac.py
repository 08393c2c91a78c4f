"""SAC training with evaluation on a schedule, checkpoints, resume and a progress bar."""

from __future__ import annotations

import csv
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.logger import configure
from tqdm import tqdm

from tdcr.agents.config import SacConfig
from tdcr.agents.policy_file import save_actor_of, warm_start
from tdcr.io import atomic_path, write_json_atomic

Evaluator = Callable[[Callable[[np.ndarray], np.ndarray]], dict[str, float]]
"""Deterministic policy → metrics (must include ``score_mm``: lower is better)."""


class TdcrSAC(SAC):
    """SB3 SAC that can act with its (warm-started) policy before ``learning_starts``."""

    def __init__(self, *args, policy_warmup: bool = False, **kwargs) -> None:
        self.policy_warmup = policy_warmup
        super().__init__(*args, **kwargs)

    def _sample_action(self, learning_starts: int, action_noise=None, n_envs: int = 1):
        return super()._sample_action(0 if self.policy_warmup else learning_starts, action_noise, n_envs)


def deterministic(model: SAC) -> Callable[[np.ndarray], np.ndarray]:
    """The mean action of ``model``'s policy."""
    return lambda observation: model.predict(observation, deterministic=True)[0]


def evaluation_schedule(
    total_steps: int, n_evaluations: int, episode_steps: int = 200, early: float = 2.0
) -> list[int]:
    """``n_evaluations`` step counts from 0 (the initial policy) to ``total_steps``.

    Evaluation k of n sits at total·(k/(n−1))^early rounded to an episode end; ``early = 1``
    spaces them evenly, 2 (default) puts half of them in the first quarter (the thesis
    recommends evaluating often early). Duplicates after rounding are dropped, so short
    runs may get fewer.
    """
    if n_evaluations < 2:
        raise ValueError(f"n_evaluations must be >= 2 (the start and the end). Got {n_evaluations}")
    fractions = (np.arange(n_evaluations) / (n_evaluations - 1)) ** early
    steps = np.round(fractions * total_steps / episode_steps) * episode_steps
    return sorted({int(min(s, total_steps)) for s in steps} | {int(total_steps)})


@dataclass
class TrainState:
    """What a run has done so far (saved in checkpoints and at the end)."""

    evaluations: list[dict[str, Any]] = field(default_factory=list)
    wall_seconds: float = 0.0


class EvaluationCallback(BaseCallback):
    """Evaluate the deterministic policy at the scheduled step counts; log CSV + TensorBoard."""

    def __init__(
        self,
        evaluator: Evaluator,
        schedule: list[int],
        state: TrainState,
        csv_path: Path,
        reset_after: bool = True,
    ) -> None:
        super().__init__()
        self.evaluator, self.state, self.csv_path = evaluator, state, csv_path
        done = {e["step"] for e in state.evaluations}
        self.pending = [s for s in schedule if s not in done]
        self.reset_after = reset_after

    def evaluate_now(self) -> dict[str, Any]:
        metrics = {"step": int(self.num_timesteps), **self.evaluator(deterministic(self.model))}
        self.state.evaluations.append(metrics)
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


def rng_states() -> dict[str, Any]:
    """PyTorch's and NumPy's global generators (SB3 samples its replay batches with NumPy's),
    as plain tensors and numbers so that ``torch.load(weights_only=True)`` reads them."""
    _, keys, position, has_gauss, gauss = np.random.get_state()
    return {
        "torch": torch.get_rng_state(),
        "numpy_keys": torch.from_numpy(keys.astype(np.int64)),
        "numpy_position": int(position),
        "numpy_has_gauss": int(has_gauss),
        "numpy_gauss": float(gauss),
    }


def restore_rng_states(states: dict[str, Any]) -> None:
    """Undo :func:`rng_states`."""
    torch.set_rng_state(states["torch"])
    keys = states["numpy_keys"].numpy().astype(np.uint32)
    np.random.set_state(
        ("MT19937", keys, states["numpy_position"], states["numpy_has_gauss"], states["numpy_gauss"])
    )


class CheckpointCallback(BaseCallback):
    """Every ``every`` steps: model (+ optimisers, entropy coefficient, counters), replay
    buffer, RNG states and the run state, each written atomically into ``folder``."""

    def __init__(self, folder: Path, every: int, state: TrainState) -> None:
        super().__init__()
        self.folder, self.every, self.state = folder, every, state

    def save(self) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        with atomic_path(self.folder / "model.zip") as temporary:
            self.model.save(temporary)
        with atomic_path(self.folder / "replay_buffer.pkl") as temporary:
            self.model.save_replay_buffer(temporary)
        with atomic_path(self.folder / "rng.pt") as temporary:
            torch.save(rng_states(), temporary)
        write_json_atomic(
            self.folder / "state.json",
            {"num_timesteps": int(self.model.num_timesteps), "evaluations": self.state.evaluations},
        )

    def _on_step(self) -> bool:
        if self.every and self.num_timesteps % self.every == 0:
            self.save()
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


@dataclass
class TrainResult:
    model: SAC
    state: TrainState
    folder: Path


def train_sac(
    env,
    config: SacConfig,
    total_steps: int,
    folder: Path,
    evaluator: Evaluator,
    schedule: list[int],
    init_policy: Path | None = None,
    checkpoint_every: int = 2000,
    resume: bool = False,
    progress: bool = False,
    run_metadata: dict[str, Any] | None = None,
) -> TrainResult:
    """Train (or resume) SAC on ``env`` for ``total_steps`` environment steps.

    ``folder`` receives ``run.json`` (the resolved config), ``evaluations.csv``, TensorBoard
    and CSV logs, ``checkpoint/`` and at the end ``model.zip`` and ``policy.pt``.
    """
    folder = Path(folder)
    checkpoint = folder / "checkpoint"
    state = TrainState()
    kwargs = config.sb3_kwargs()
    if resume and (checkpoint / "model.zip").exists():
        model = TdcrSAC.load(checkpoint / "model.zip", env=env, device="cpu")
        model.load_replay_buffer(checkpoint / "replay_buffer.pkl")
        saved = json.loads((checkpoint / "state.json").read_text())
        state.evaluations = saved["evaluations"]
        restore_rng_states(torch.load(checkpoint / "rng.pt", weights_only=True))
    elif resume:
        raise FileNotFoundError(f"{checkpoint / 'model.zip'}: no checkpoint to resume from")
    else:
        if (folder / "policy.pt").exists() or (checkpoint / "model.zip").exists():
            raise FileExistsError(
                f"{folder} already holds a run; pass --resume to continue it or choose another --out"
            )
        folder.mkdir(parents=True, exist_ok=True)
        model = TdcrSAC("MlpPolicy", env, **kwargs)
        init_metadata = warm_start(model, init_policy) if init_policy else None
        write_json_atomic(
            folder / "run.json",
            {
                "sac": config.to_dict(),
                "total_steps": total_steps,
                "schedule": schedule,
                "init": str(init_policy or "random"),
                "init_metadata": init_metadata,
                **(run_metadata or {}),
            },
        )
    model.set_logger(configure(str(folder / "logs"), ["csv", "tensorboard"]))
    evaluation = EvaluationCallback(evaluator, schedule, state, folder / "evaluations.csv")
    callbacks = CallbackList(
        [
            evaluation,
            CheckpointCallback(checkpoint, checkpoint_every, state),
            ProgressCallback(total_steps, state, progress),
        ]
    )
    started = time.perf_counter()
    if not resume and 0 in schedule:
        evaluation.init_callback(model)
        evaluation.pending.remove(0)
        evaluation.evaluate_now()
    remaining = total_steps - model.num_timesteps
    if remaining > 0:
        model.learn(remaining, callback=callbacks, reset_num_timesteps=False)
    state.wall_seconds = time.perf_counter() - started
    model.save(folder / "model.zip")
    save_actor_of(
        model, folder / "policy.pt", {"trained_steps": int(model.num_timesteps), **(run_metadata or {})}
    )
    write_json_atomic(
        folder / "result.json",
        {
            "num_timesteps": int(model.num_timesteps),
            "evaluations": state.evaluations,
            "wall_seconds": state.wall_seconds,
        },
    )
    return TrainResult(model, state, folder)
