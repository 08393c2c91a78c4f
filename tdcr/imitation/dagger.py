"""DAgger from MPC (Ross et al. 2011): the SAC actor trained on MPC's actions at the states
the student itself visits on the model.

Round 0 rolls out MPC on the model env (global task: start and goal from the 3 × 3 grid of
settled points, as the sim expert trains on); every later round rolls out a mixture: each
step executes MPC's action with probability β_i = ``beta_decay``^i, else the current
student's. MPC labels *every* visited state (it shadows the rollout: its warm start and its
disturbance estimate follow the commands that were really applied), all labelled states are
aggregated, and the student is re-fitted on the aggregate after each round by
:func:`tdcr.imitation.clone.clone` (the behaviour-cloning fit: same network, tanh squashing,
MSE of the mean action, held-out episodes, early stopping). The result is a policy file like
the behaviour-cloned student's: ``tdcr train --init`` and the residual guide accept it.

``parallel_envs`` environments are stepped in lockstep so that MPC labels them in one
batched solve.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from tdcr.control import MpcConfig
from tdcr.envs import GlobalTask, NarxBackend, ReachEnv
from tdcr.envs.registration import settled_position, tip_of
from tdcr.errors import TdcrError
from tdcr.imitation.clone import CloneConfig, clone, save_student
from tdcr.io import write_bytes_atomic, write_json_atomic
from tdcr.policies.demonstrations import Demonstrations, TransitionRecorder
from tdcr.policies.mpc import controller_for, policy_rollouts
from tdcr.policies.policy_file import PolicyFile
from tdcr.policies.setup import RunSpec, assemble
from tdcr.sac.config import SacConfig
from tdcr.sysid.narx import NarxModel


@dataclass(frozen=True)
class DaggerConfig:
    """Knobs of DAgger from MPC (defaults: a few minutes of one core)."""

    rounds: int = 4
    """Aggregation rounds after round 0 (MPC alone)."""
    episodes_per_round: int = 8
    episode_steps: int = 100
    """Steps per episode (100 = 2.5 s: MPC settles within about 1 s)."""
    parallel_envs: int = 8
    """Environments stepped together (one batched MPC solve per step)."""
    beta_decay: float = 0.5
    """Round i executes MPC's action with probability beta_decay**i (round 0: always)."""
    goal_commands: int = 64
    """Start/goal pairs besides the 3 × 3 grid's: this many random commands, uniform within
    the grid's command range, and where the model settles at them. The protocol's 12 goals
    lie between the grid's points (:func:`tdcr.envs.evaluation.evaluation_goals`), so a
    student that saw only the grid's 9 goals must interpolate its steady-state commands
    (0: the grid only, as the sim expert trains; quick model: 64 instead of 0 took the
    steady-state error on the twin from 8.5 to 6.1 mm, benchmarks/RESULTS.md)."""
    max_epochs: int = 200
    """Epoch cap of each re-fit (early stopping on held-out episodes as in cloning)."""
    seed: int = 0

    def __post_init__(self) -> None:
        if min(self.rounds + 1, self.episodes_per_round, self.episode_steps, self.parallel_envs) < 1:
            raise TdcrError("rounds must be >= 0; episodes_per_round, episode_steps, parallel_envs >= 1")
        if self.goal_commands < 0:
            raise TdcrError(f"goal_commands must be >= 0. Got {self.goal_commands}")
        if not 0 <= self.beta_decay <= 1 or self.max_epochs < 1:
            raise TdcrError("beta_decay must lie in [0, 1] and max_epochs be >= 1")


@dataclass
class DaggerRun:
    """What :func:`train_dagger` produced."""

    policy: Path
    rounds: list[dict]
    """Per round: β, transitions aggregated, the fit's summary, MPC's label cost."""


def with_random_goals(
    backend: NarxBackend, commands: np.ndarray, points: np.ndarray, extra: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """The grid's (command, goal) pairs and ``extra`` more: random commands, uniform within the
    grid's command range, with where ``backend``'s tip settles at them."""
    drawn = rng.uniform(commands.min(axis=0), commands.max(axis=0), (extra, commands.shape[1]))
    settled = tip_of(backend, np.array([settled_position(backend, command) for command in drawn]))
    settled = settled.reshape(extra, points.shape[1])
    return np.vstack([commands, drawn]), np.vstack([points, settled])


def collect_round(
    envs: list[ReachEnv],
    mpc,
    student: PolicyFile | None,
    beta: float,
    episodes: int,
    first_episode: int,
    rng: np.random.Generator,
    recorder: TransitionRecorder,
) -> None:
    """``episodes`` episodes in lockstep batches; MPC's action is the label of every state."""
    for start in range(0, episodes, len(envs)):
        batch = envs[: min(len(envs), episodes - start)]
        observations = np.stack([env.reset(seed=int(rng.integers(2**31)))[0] for env in batch])
        mpc.reset()
        for step in range(batch[0].task.episode_steps):
            labels = mpc.act_batch(observations)
            executed = labels
            if student is not None:
                own = student.mean_actions(torch.as_tensor(observations)).numpy()
                executed = np.where(rng.random(len(batch))[:, None] < beta, labels, own)
            last = step == batch[0].task.episode_steps - 1
            following = []
            for i, env in enumerate(batch):
                next_observation, reward, _, _, info = env.step(executed[i])
                recorder.add(
                    first_episode + start + i,
                    step,
                    observations[i],
                    labels[i],
                    reward,
                    next_observation,
                    info,
                    last,
                )
                following.append(next_observation)
            observations = np.stack(following)


def train_dagger(
    model_path: Path,
    folder: Path,
    config: DaggerConfig,
    mpc_config: MpcConfig,
    progress: bool = True,
) -> DaggerRun:
    """DAgger rounds on the model; writes ``dagger.pt`` (and one file per round) and ``dagger.json``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    model = NarxModel.load(Path(model_path))
    assembled = assemble(RunSpec(backend="model", model_path=str(model_path), task="global"))
    description = assembled.description
    commands, points = np.array(description["points_commands_mm"]), np.array(description["points_mm"])
    rng = np.random.default_rng(config.seed)
    commands, points = with_random_goals(NarxBackend(model), commands, points, config.goal_commands, rng)
    envs = [
        ReachEnv(NarxBackend(model), GlobalTask(commands, points, episode_steps=config.episode_steps))
        for _ in range(config.parallel_envs)
    ]
    mpc = controller_for(model, envs[0].backend, mpc_config)
    recorder = TransitionRecorder()
    student: PolicyFile | None = None
    rounds: list[dict] = []
    for index in tqdm(range(config.rounds + 1), desc="DAgger rounds", disable=not progress):
        beta = config.beta_decay**index
        collect_round(
            envs,
            mpc,
            student,
            beta,
            config.episodes_per_round,
            index * config.episodes_per_round,
            rng,
            recorder,
        )
        demos: Demonstrations = recorder.demonstrations()
        fit = clone(
            demos,
            envs[0],
            SacConfig(seed=config.seed),
            CloneConfig(seed=config.seed + index, max_epochs=config.max_epochs),
        )
        path = folder / f"dagger-round{index}.pt"
        metadata = {
            "made_by": "DAgger on MPC labels",
            "round": index,
            "model": str(model_path),
            "mpc": mpc.config.to_dict(),
            "dagger": asdict(config),
        }
        save_student(fit, path, metadata)
        student = PolicyFile(path)
        rounds.append({"round": index, "beta": beta, "transitions": len(demos.step), **fit.summary()})
    final = folder / "dagger.pt"
    write_bytes_atomic(final, path.read_bytes())
    write_json_atomic(
        folder / "dagger.json",
        {
            "policy": str(final),
            "config": asdict(config),
            "mpc": mpc.config.to_dict(),
            "model": str(model_path),
            "rounds": rounds,
            "mpc_solves": mpc.stats.summary(),
        },
    )
    return DaggerRun(final, rounds)


def dagger_study(
    model_path: Path,
    folder: Path,
    config: DaggerConfig,
    mpc_config: MpcConfig,
    others: dict[str, Path] | None = None,
    twin_config: dict | None = None,
    plant: bool = True,
) -> dict:
    """Train the DAgger student, then evaluate it beside ``others`` (e.g. the behaviour-cloned
    student) on the protocol, on the model and (``plant``) on the twin."""
    if "dagger" in (others or {}):
        raise TdcrError("a policy to compare is named 'dagger', like the DAgger student; rename its file")
    run = train_dagger(model_path, folder, config, mpc_config)
    backends = ("model", "plant") if plant else ("model",)
    policies = {"dagger": run.policy, **(others or {})}
    comparison = policy_rollouts(model_path, policies, folder, twin_config, backends)
    write_json_atomic(Path(folder) / "comparison.json", comparison)
    return {"policy": str(run.policy), "rounds": run.rounds, "comparison": comparison}
