"""Demonstrations and behaviour cloning (thesis §3.4.2, eq. 2.33).

Each expert input sequence is replayed in the model environment, so the observations are
exactly the ones the environment defines; the demonstrations are stored in the schema of
:mod:`tdcr.agents.demonstrations`. The student is the SAC actor of the agent it will
warm-start (same layers, same tanh squashing), trained by supervised learning on its mean
action (MSE to the expert's action), with trajectories held out for validation and early
stopping; it is saved as a policy file that ``tdcr train --init`` accepts.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from tdcr.agents.config import SacConfig
from tdcr.agents.demonstrations import Demonstrations, TransitionRecorder
from tdcr.agents.policy_file import PolicyFile, mean_action, save_actor_of
from tdcr.agents.sac import TdcrSAC
from tdcr.envs import LocalTask, NarxBackend, PlantBackend, ReachEnv
from tdcr.envs.evaluation import evaluation_goals, plot_rollout, rollout, step_reference
from tdcr.experts.trajectories import ExpertSet
from tdcr.plant import TwinConfig
from tdcr.plant.config import TRACKER_RATE_HZ
from tdcr.plant.factory import build_plant
from tdcr.plant.safety import SafePlant
from tdcr.plotting import new_figure, save_figure
from tdcr.sysid.narx import NarxModel


def replay_experts(model: NarxModel, experts: ExpertSet) -> Demonstrations:
    """Run every expert input sequence in the model env from its start point."""
    settle_s = experts.metadata.get("settle_steps", 120) / TRACKER_RATE_HZ
    backend = NarxBackend(model, settle_s=settle_s)
    recorder = TransitionRecorder()
    for index in range(len(experts)):
        start = experts.points_commands_mm[experts.start[index]]
        goal = experts.points_mm[experts.goal[index]]
        env = ReachEnv(backend, LocalTask(goal, start_command=start))
        observation, _ = env.reset(seed=index)
        inputs = experts.inputs_mm[index]
        for step, command in enumerate(inputs):
            action = command / backend.tendon_limit_mm
            next_observation, reward, _, _, info = env.step(action)
            recorder.add(
                index, step, observation, action, reward, next_observation, info, step == len(inputs) - 1
            )
            observation = next_observation
    return recorder.demonstrations()


@dataclass(frozen=True)
class CloneConfig:
    """Supervised training of the student (the SAC actor) on the demonstrations."""

    validation_fraction: float = 0.15
    """Share of trajectories held out (whole trajectories, chosen at random)."""
    batch_size: int = 256
    learning_rate: float = 1e-3
    max_epochs: int = 300
    patience: int = 20
    """Epochs without validation improvement before stopping (best weights kept)."""
    seed: int = 0


@dataclass
class CloneResult:
    model: TdcrSAC
    train_mse: list[float]
    validation_mse: list[float]
    best_epoch: int

    def summary(self) -> dict:
        return {
            "epochs": len(self.train_mse),
            "best_epoch": self.best_epoch,
            "train_mse": self.train_mse[self.best_epoch],
            "validation_mse": self.validation_mse[self.best_epoch],
        }


def clone(demos: Demonstrations, env, sac_config: SacConfig, config: CloneConfig) -> CloneResult:
    """Fit a fresh SAC actor's mean action to the expert actions (MSE, early stopping)."""
    torch.manual_seed(config.seed)
    model = TdcrSAC("MlpPolicy", env, **sac_config.sb3_kwargs())
    actor = model.actor
    rng = np.random.default_rng(config.seed)
    episodes = np.unique(demos.episode)
    held_out = rng.choice(
        episodes, size=max(1, round(config.validation_fraction * len(episodes))), replace=False
    )
    is_val = np.isin(demos.episode, held_out)
    tensors = {
        name: torch.as_tensor(getattr(demos, name), dtype=torch.float32) for name in ("observation", "action")
    }
    train_idx, val_idx = np.nonzero(~is_val)[0], np.nonzero(is_val)[0]
    optimiser = torch.optim.Adam(
        list(actor.latent_pi.parameters()) + list(actor.mu.parameters()), lr=config.learning_rate
    )

    def student(observations: torch.Tensor) -> torch.Tensor:
        return mean_action(actor, actor.extract_features(observations, actor.features_extractor))

    def mse(indices: np.ndarray) -> float:
        with torch.no_grad():
            predicted = student(tensors["observation"][indices])
            return float(((predicted - tensors["action"][indices]) ** 2).mean())

    train_curve, val_curve, best, best_state, since = [], [], float("inf"), None, 0
    for _epoch in range(config.max_epochs):
        for batch in np.array_split(rng.permutation(train_idx), max(1, len(train_idx) // config.batch_size)):
            loss = ((student(tensors["observation"][batch]) - tensors["action"][batch]) ** 2).mean()
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
        train_curve.append(mse(train_idx))
        val_curve.append(mse(val_idx))
        if val_curve[-1] < best:
            best, since = val_curve[-1], 0
            best_state = {k: v.clone() for k, v in actor.state_dict().items()}
        else:
            since += 1
            if since >= config.patience:
                break
    actor.load_state_dict(best_state)
    return CloneResult(model, train_curve, val_curve, int(np.argmin(val_curve)))


def save_student(result: CloneResult, path: Path, metadata: dict) -> Path:
    return save_actor_of(result.model, path, {"made_by": "behaviour cloning", **result.summary(), **metadata})


def plot_clone_curve(result: CloneResult, path: Path) -> Path:
    """Train and held-out MSE per epoch, with the kept epoch."""
    figure, ax = new_figure()
    ax.semilogy(result.train_mse, label="train")
    ax.semilogy(result.validation_mse, label="held-out trajectories")
    ax.axvline(result.best_epoch, color="k", ls=":", lw=0.8, label=f"kept: epoch {result.best_epoch}")
    ax.set(xlabel="epoch", ylabel="MSE of the mean action", title="Behaviour cloning (eq. 2.33)")
    ax.legend()
    ax.grid(alpha=0.3)
    return save_figure(figure, path)


def student_rollouts(student_path: Path, model_path: Path, experts_set, folder: Path, plant_config) -> dict:
    """The student closed loop on the 12-goal step reference, on the model and on the plant (fig. 4.8)."""
    policy = PolicyFile(student_path)
    reference = step_reference(evaluation_goals(experts_set.points_mm))
    backends = {"model": NarxBackend(NarxModel.load(model_path))}
    if plant_config is not None:
        backends["plant"] = PlantBackend(SafePlant(build_plant(plant_config)))
    results = {}
    for name, backend in backends.items():
        result = rollout(policy, backend, reference)
        plot = plot_rollout(result, folder / f"student_{name}.png", f"Student on the {name}")
        results[name] = {**result.metrics(), "plot": str(plot)}
    return results


@dataclass
class CloneRun:
    """What :func:`clone_students` produced."""

    demos_path: Path
    transitions: int
    students: dict[int, Path]
    summaries: dict[int, dict]
    curve: Path
    """Learning curve of the first seed's student."""
    evaluation: dict
    """The first seed's student closed loop on the model (and the plant)."""


def clone_students(
    model_path: Path,
    experts_path: Path,
    folder: Path,
    seeds: list[int],
    max_epochs: int,
    plant_config: TwinConfig | None,
    pattern: str = "student-seed{seed}.pt",
) -> CloneRun:
    """Replay the experts into ``demos.parquet`` once, clone one student per seed (the student
    of seed k starts from SAC's seed-k actor), plot and evaluate the first one."""
    model, experts = NarxModel.load(model_path), ExpertSet.load(experts_path)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    demos = replay_experts(model, experts)
    demos_path = folder / "demos.parquet"
    demos.to_parquet(
        demos_path,
        {
            "env_id": "tdcr/Reach-v0",
            "model": str(model_path),
            "experts": str(experts_path),
            "observation": "ReachEnv: 10 frames x 9",
        },
    )
    students, summaries, curve = {}, {}, folder / "clone_curve.png"
    for seed in seeds:
        env = ReachEnv(NarxBackend(model), LocalTask(experts.points_mm[0]))
        result = clone(demos, env, SacConfig(seed=seed), CloneConfig(seed=seed, max_epochs=max_epochs))
        students[seed] = save_student(
            result,
            folder / pattern.format(seed=seed),
            {"seed": seed, "experts": str(experts_path), "model": str(model_path)},
        )
        summaries[seed] = result.summary()
        if seed == seeds[0]:
            plot_clone_curve(result, curve)
    evaluation = student_rollouts(students[seeds[0]], model_path, experts, folder, plant_config)
    return CloneRun(demos_path, len(demos.step), students, summaries, curve, evaluation)
