"""SAC training with evaluation on a schedule, checkpoints, resume and a progress bar."""

from __future__ import annotations

import csv
import json
import time
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.logger import configure
from tqdm import tqdm

from tdcr.agents.config import SacConfig, WarmStartConfig
from tdcr.agents.critics import RegularisedCriticPolicy, critic_update, pretrain_critic
from tdcr.agents.env_state import (
    ENV_STATE_FILE,
    EnvStateError,
    load_env_state,
    load_values,
    save_env_state,
    write_state_file,
)
from tdcr.agents.guides import JumpStart, Policy, ResidualAction, residual_policy
from tdcr.agents.policy_file import PolicyFile, mean_action, save_actor_of, warm_start
from tdcr.agents.replay import MixedReplayBuffer
from tdcr.envs.tasks import EPISODE_STEPS
from tdcr.errors import TdcrError
from tdcr.io import atomic_path, write_json_atomic

Evaluator = Callable[[Policy], dict[str, float]]
"""Deterministic policy → metrics; must include ``score_mm`` (mm, lower is better) and ``return``
(the sum of rewards, higher is better: it selects the best policy, :func:`best_evaluation`)."""


class TdcrSAC(SAC):
    """SB3 SAC with four additions, all off by default:

    * ``policy_warmup``: act with the (warm-started) policy before ``learning_starts``
      instead of uniformly at random;
    * ``critic_only_steps``: until that many plant steps, updates train the critics only;
    * an ``info["guide_action"]`` (from :class:`tdcr.agents.guides.JumpStart`) replaces the
      agent's own action in the replay buffer: the transition that really happened is stored;
    * ``prior_regularisation`` β with ``prior_policy`` μ₀ (set after construction, not saved):
      after each ``train()`` call (once per plant step, whatever the UTD: at UTD 4 one pull
      per four actor steps), one actor step on β·‖μ(s) − μ₀(s)‖² over a replay batch.
    """

    def __init__(
        self,
        *args,
        policy_warmup: bool = False,
        critic_only_steps: int = 0,
        prior_regularisation: float = 0.0,
        **kwargs,
    ) -> None:
        self.policy_warmup = policy_warmup
        self.critic_only_steps = critic_only_steps
        self.prior_regularisation = prior_regularisation
        self.prior_policy: PolicyFile | None = None
        super().__init__(*args, **kwargs)

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "prior_policy"]

    def _sample_action(self, learning_starts: int, action_noise=None, n_envs: int = 1):
        return super()._sample_action(0 if self.policy_warmup else learning_starts, action_noise, n_envs)

    def _store_transition(self, replay_buffer, buffer_action, new_obs, reward, dones, infos) -> None:
        guided = [i for i, info in enumerate(infos) if "guide_action" in info]
        if guided:
            buffer_action = np.array(buffer_action, copy=True)
            for i in guided:
                buffer_action[i] = infos[i]["guide_action"]
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        if self.num_timesteps > self.critic_only_steps:
            super().train(gradient_steps, batch_size)
            if self.prior_regularisation and self.prior_policy is not None:
                self._regularise_towards_prior(batch_size)
            return
        self.policy.set_training_mode(True)
        losses = [
            critic_update(self, self.replay_buffer.sample(batch_size, env=self._vec_normalize_env))
            for _ in range(gradient_steps)
        ]
        self._n_updates += gradient_steps
        self.logger.record("train/critic_loss", float(np.mean(losses)))

    def _regularise_towards_prior(self, batch_size: int) -> None:
        observations = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env).observations
        mean = mean_action(
            self.actor, self.actor.extract_features(observations, self.actor.features_extractor)
        )
        loss = (
            self.prior_regularisation
            * ((mean - self.prior_policy.mean_actions(observations)) ** 2).sum(1).mean()
        )
        self.actor.optimizer.zero_grad()
        loss.backward()
        self.actor.optimizer.step()
        self.logger.record("train/prior_regularisation_loss", float(loss.detach()))


def deterministic(model: SAC) -> Policy:
    """The mean action of ``model``'s policy."""
    return lambda observation: model.predict(observation, deterministic=True)[0]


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


@dataclass
class TrainState:
    """What a run has done so far (saved in checkpoints and at the end)."""

    evaluations: list[dict[str, Any]] = field(default_factory=list)
    wall_seconds: float = 0.0


BEST_POLICY = "best_policy.pt"
"""The best evaluated policy of a run, beside the final ``policy.pt`` (same format)."""


def best_evaluation(evaluations: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The evaluation with the highest ``return`` (the earliest of equals), with its ``index``
    in the run: the thesis's best rollout ("the highest return on the validation trajectory",
    figs. 4.11, 4.12, 4.16). None before the first evaluation."""
    if not evaluations:
        return None
    index = max(range(len(evaluations)), key=lambda k: (evaluations[k]["return"], -k))
    return {"index": index, **evaluations[index]}


class EvaluationCallback(BaseCallback):
    """Evaluate the deterministic policy at the scheduled step counts; log CSV + TensorBoard.

    ``on_best`` (optional) is called with :func:`best_evaluation` whenever an evaluation's
    return beats every earlier one of the run (a resumed run's earlier ones included), so the
    policy at that moment can be kept (:data:`BEST_POLICY`).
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


def rng_states(model: SAC | None = None) -> dict[str, Any]:
    """PyTorch's and NumPy's global generators (SB3 samples its replay batches with NumPy's)
    and, given ``model``, its action space's (random actions before ``learning_starts``), as
    plain tensors, numbers and strings so that ``torch.load(weights_only=True)`` reads them."""
    _, keys, position, has_gauss, gauss = np.random.get_state()
    states = {
        "torch": torch.get_rng_state(),
        "numpy_keys": torch.from_numpy(keys.astype(np.int64)),
        "numpy_position": int(position),
        "numpy_has_gauss": int(has_gauss),
        "numpy_gauss": float(gauss),
    }
    if model is not None:
        states["action_space"] = json.dumps(model.action_space.np_random.bit_generator.state)
    return states


def restore_rng_states(states: dict[str, Any], model: SAC | None = None) -> None:
    """Undo :func:`rng_states` (the action space's generator too, given ``model``)."""
    torch.set_rng_state(states["torch"])
    keys = states["numpy_keys"].numpy().astype(np.uint32)
    np.random.set_state(
        ("MT19937", keys, states["numpy_position"], states["numpy_has_gauss"], states["numpy_gauss"])
    )
    if model is not None and "action_space" in states:
        model.action_space.np_random.bit_generator.state = json.loads(states["action_space"])


MODEL_STATE_KEYS = (
    "_last_obs",
    "_last_episode_starts",
    "_last_original_obs",
    "ep_info_buffer",
    "ep_success_buffer",
)
"""Entries of SB3's ``model.zip`` that change during a run and that SB3 pickles: a checkpoint
keeps them in ``model_state.npz`` (arrays + JSON) instead."""
BUFFER_FIELDS = (
    "observations",
    "next_observations",
    "actions",
    "rewards",
    "dones",
    "timeouts",
    "pos",
    "full",
)
"""What a checkpoint keeps of the (online) replay buffer, in ``replay_buffer.npz``."""


def pickled_entries(model_zip: Path) -> list[str]:
    """Keys of SB3's ``data`` document in ``model_zip`` that SB3 would unpickle on load."""
    try:
        with zipfile.ZipFile(model_zip) as archive:
            data = json.loads(archive.read("data"))
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as error:
        raise EnvStateError(f"{model_zip}: not a readable SB3 model ({error})") from error
    if not isinstance(data, dict):
        raise EnvStateError(f"{model_zip}: not an SB3 model (its data is not a JSON object)")
    return [key for key, value in data.items() if isinstance(value, dict) and ":serialized:" in value]


def load_without_unpickling(model_zip: Path, template: SAC, model_state: dict[str, Any]) -> SAC:
    """The model in ``model_zip``, loaded without running any pickle: every entry SB3 pickled
    is replaced (SB3's ``custom_objects``) by the fresh ``template``'s (classes, spaces,
    schedules: built from the run's own options) or by ``model_state``'s (what changes
    during a run); the networks and optimisers are read with ``torch.load(weights_only=True)``."""
    pickled = pickled_entries(model_zip)
    replacements = {
        key: model_state[key] if key in MODEL_STATE_KEYS else getattr(template, key)
        for key in pickled
        if key in model_state or (key not in MODEL_STATE_KEYS and hasattr(template, key))
    }
    unknown = sorted(set(pickled) - replacements.keys())
    if unknown:
        raise EnvStateError(
            f"{model_zip}: holds pickled entries {unknown} that a resume does not rebuild; it was not "
            "written by this tdcr's checkpoints: delete the checkpoint to start afresh"
        )
    return type(template).load(model_zip, custom_objects=replacements, device="cpu")


def restore_replay_buffer(buffer, saved: dict[str, Any], path: Path) -> None:
    """Fill the fresh ``buffer`` with the arrays saved in ``path`` (shapes must match)."""
    for name in BUFFER_FIELDS:
        value, current = saved.get(name) if isinstance(saved, dict) else None, getattr(buffer, name)
        if isinstance(current, np.ndarray):
            if (
                not isinstance(value, np.ndarray)
                or value.shape != current.shape
                or value.dtype != current.dtype
            ):
                raise EnvStateError(
                    f"{path}: {name} is {getattr(value, 'shape', value)!r}, this run's buffer has shape "
                    f"{current.shape} ({current.dtype}); resume with the options the run was started with"
                )
        elif type(value) is not type(current):
            raise EnvStateError(f"{path}: {name} is {value!r}, expected a {type(current).__name__}")
        setattr(buffer, name, value)


class CheckpointCallback(BaseCallback):
    """Every ``every`` steps, once the step's transition is stored and its gradient steps are
    done (at the start of the next rollout), writes atomically into ``folder``: the model
    (+ optimisers, entropy coefficient, counters; ``model.zip``), what of it changes during
    the run (the last observation, episode statistics; ``model_state.npz``), the replay
    buffer (``replay_buffer.npz``), the RNG states (``rng.pt``), the environment's state
    (``environment.npz``) and the run state (``state.json``).

    Nothing of a checkpoint is unpickled on resume (:meth:`load`): the npz files are read with
    ``allow_pickle=False``, ``rng.pt`` and the networks with ``torch.load(weights_only=True)``,
    and the entries SB3 pickles into ``model.zip`` are rebuilt from the run's own options.
    The environment (every wrapper, the task, the backend and its plant: the twin's physics,
    creep and tracker generator included) is saved as arrays and JSON
    (:mod:`tdcr.agents.env_state`) when it can be; one that cannot (a bench behind a socket)
    is reset on resume instead.
    """

    def __init__(self, folder: Path, every: int, state: TrainState) -> None:
        super().__init__()
        self.folder, self.every, self.state = folder, every, state
        self._started_at = 0

    def save(self) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        with atomic_path(self.folder / "model.zip") as temporary:
            self.model.save(temporary)
        write_state_file(
            self.folder / "model_state.npz", {k: getattr(self.model, k) for k in MODEL_STATE_KEYS}
        )
        buffer = self.model.replay_buffer
        write_state_file(
            self.folder / "replay_buffer.npz", {name: getattr(buffer, name) for name in BUFFER_FIELDS}
        )
        with atomic_path(self.folder / "rng.pt") as temporary:
            torch.save(rng_states(self.model), temporary)
        self._save_environment()
        write_json_atomic(
            self.folder / "state.json",
            {"num_timesteps": int(self.model.num_timesteps), "evaluations": self.state.evaluations},
        )

    def _save_environment(self) -> None:
        """Save the training envs' state, or remove a stale one if they cannot be saved."""
        path = self.folder / ENV_STATE_FILE
        if not save_env_state(self.training_env.envs, path):
            path.unlink(missing_ok=True)

    @staticmethod
    def load(folder: Path, env: gym.Env, template: SAC) -> SAC:
        """The model checkpointed in ``folder`` (``template``: a fresh model of the run's
        options, for what SB3 would unpickle), set to continue on ``env`` where it stopped:
        replay buffer, RNG states and the environment's state restored in place (the
        evaluator shares the backend); without a saved state ``env`` is reset when training
        continues. A file that does not fit gives :class:`EnvStateError` (one line)."""
        model_state = load_values(folder / "model_state.npz")
        if not isinstance(model_state, dict):
            raise EnvStateError(f"{folder / 'model_state.npz'}: holds no model state; delete the checkpoint")
        model = load_without_unpickling(folder / "model.zip", template, model_state)
        saved = folder / ENV_STATE_FILE
        model.set_env(env, force_reset=not saved.exists())
        if saved.exists():
            load_env_state(model.get_env().envs, saved)
        restore_replay_buffer(
            model.replay_buffer, load_values(folder / "replay_buffer.npz"), folder / "replay_buffer.npz"
        )
        restore_rng_states(torch.load(folder / "rng.pt", weights_only=True), model)
        return model

    def _on_training_start(self) -> None:
        self._started_at = self.model.num_timesteps

    def _on_rollout_start(self) -> None:
        steps = self.model.num_timesteps
        if self.every and steps % self.every == 0 and steps > self._started_at:
            self.save()

    def _on_step(self) -> bool:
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
    policy: Policy
    """The deployed deterministic controller (for a residual agent: guide plus correction)."""


def algorithm_class(config: SacConfig) -> type:
    if config.algorithm == "crossq":
        from sb3_contrib import CrossQ

        return CrossQ
    return TdcrSAC


def build_model(env, config: SacConfig, warm: WarmStartConfig):
    """A fresh agent for ``env``: SAC (with regularised critics and prior data if asked) or CrossQ."""
    kwargs = config.sb3_kwargs()
    if config.algorithm == "crossq":
        if warm != WarmStartConfig():
            raise TdcrError("CrossQ runs from scratch here: its actor has batch norm, unlike policy files")
        return algorithm_class(config)("MlpPolicy", env, **kwargs)
    policy: str | type = "MlpPolicy"
    if warm.regularised_critics:
        policy = RegularisedCriticPolicy
        kwargs["policy_kwargs"] = {
            **kwargs["policy_kwargs"],
            "critic_dropout": warm.critic_dropout,
            "critic_layer_norm": warm.critic_layer_norm,
        }
    if warm.prior_data:
        kwargs["replay_buffer_class"] = MixedReplayBuffer
        kwargs["replay_buffer_kwargs"] = {
            "prior_paths": tuple(warm.prior_data),
            "prior_fraction": warm.prior_fraction,
        }
    return TdcrSAC(
        policy,
        env,
        critic_only_steps=warm.critic_only_steps,
        prior_regularisation=warm.prior_regularisation,
        **kwargs,
    )


def set_action_std(actor, std: float) -> None:
    """Make the actor's exploration std (before tanh) ``std`` everywhere."""
    with torch.no_grad():
        actor.log_std.weight.zero_()
        actor.log_std.bias.fill_(float(np.log(std)))


def zero_mean_action(actor) -> None:
    """Make the actor's mean action 0 everywhere (a residual agent starts as its guide)."""
    with torch.no_grad():
        actor.mu.weight.zero_()
        actor.mu.bias.zero_()


def wrap_with_guide(env, warm: WarmStartConfig, guide: Policy | None):
    """``env`` with the guide as residual base or jump-starter (unchanged without a guide)."""
    if warm.guide == "none":
        if guide is not None:
            raise TdcrError("a guide policy was given but the warm start's guide mode is 'none'")
        return env
    if guide is None:
        raise TdcrError(f"guide mode {warm.guide!r} needs a guide policy file")
    if warm.guide == "residual":
        return ResidualAction(env, guide, warm.residual_scale)
    return JumpStart(env, guide, warm.jump_start_steps, warm.jump_start_until)


def deployed_policy(model: SAC, warm: WarmStartConfig, guide: Policy | None) -> Policy:
    """What the trained agent would run on the plant."""
    agent = deterministic(model)
    if warm.guide == "residual":
        return residual_policy(guide, warm.residual_scale, agent)
    return agent


def _needs_init(init_policy: Path | None) -> Path:
    if init_policy is None:
        raise TdcrError("prior_regularisation needs a warm-start policy (init) to stay close to")
    return init_policy


def initialise(model, warm: WarmStartConfig, init_policy: Path | None) -> dict[str, Any]:
    """Warm-start a fresh agent as ``warm`` says; returns what was done (for ``run.json``)."""
    done: dict[str, Any] = {"init_metadata": warm_start(model, init_policy) if init_policy else None}
    if warm.prior_regularisation:
        model.prior_policy = PolicyFile(_needs_init(init_policy))
    if warm.guide == "residual":
        zero_mean_action(model.actor)
    if warm.initial_action_std is not None:
        set_action_std(model.actor, warm.initial_action_std)
    if warm.critic_pretrain_steps:
        started = time.perf_counter()
        losses = pretrain_critic(
            model, model.replay_buffer.prior, warm.critic_pretrain_steps, model.batch_size
        )
        done["critic_pretraining"] = {
            "steps": warm.critic_pretrain_steps,
            "first_loss": losses[0],
            "last_loss": losses[-1],
            "seconds": time.perf_counter() - started,
        }
    return done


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
    warm: WarmStartConfig | None = None,
    guide_policy: Path | None = None,
) -> TrainResult:
    """Train (or resume) SAC on ``env`` for ``total_steps`` environment steps.

    ``warm`` (default: none) adds the warm-start techniques of :class:`WarmStartConfig`;
    ``guide_policy`` is the policy file its residual or jump-start guide runs.
    ``folder`` receives ``run.json`` (the resolved config), ``evaluations.csv``, TensorBoard
    and CSV logs, ``checkpoint/``, ``best_policy.pt`` (rewritten atomically whenever an
    evaluation's return beats the run's best so far; its metadata's ``best_evaluation`` says
    which) and at the end ``model.zip`` and ``policy.pt`` (policy files: SAC only, a CrossQ
    actor has batch renormalisation, which policy files do not describe).
    """
    folder = Path(folder)
    checkpoint = folder / "checkpoint"
    state = TrainState()
    warm = warm or WarmStartConfig()
    guide = PolicyFile(guide_policy) if guide_policy else None
    env = wrap_with_guide(env, warm, guide)
    if resume and (checkpoint / "model.zip").exists():
        model = CheckpointCallback.load(checkpoint, env, build_model(env, config, warm))
        state.evaluations = json.loads((checkpoint / "state.json").read_text())["evaluations"]
        if isinstance(env, JumpStart):
            env.total_steps = int(model.num_timesteps)
        if warm.prior_regularisation:
            model.prior_policy = PolicyFile(_needs_init(init_policy))
    elif resume:
        raise FileNotFoundError(f"{checkpoint / 'model.zip'}: no checkpoint to resume from")
    else:
        if (folder / "model.zip").exists() or (checkpoint / "model.zip").exists():
            raise FileExistsError(
                f"{folder} already holds a run; pass --resume to continue it or choose another --out"
            )
        folder.mkdir(parents=True, exist_ok=True)
        model = build_model(env, config, warm)
        initialised = initialise(model, warm, init_policy)
        write_json_atomic(
            folder / "run.json",
            {
                "sac": config.to_dict(),
                "warm_start": warm.to_dict(),
                "total_steps": total_steps,
                "schedule": schedule,
                "init": str(init_policy or "random"),
                "guide": str(guide_policy) if guide_policy else None,
                **initialised,
                **(run_metadata or {}),
            },
        )
    model.set_logger(configure(str(folder / "logs"), ["csv", "tensorboard"]))
    policy = deployed_policy(model, warm, guide)

    def keep_best(best: dict[str, Any]) -> None:
        metadata = policy_metadata(model, warm, guide_policy, run_metadata)
        save_actor_of(model, folder / BEST_POLICY, {**metadata, "best_evaluation": best})

    evaluation = EvaluationCallback(
        evaluator,
        policy,
        schedule,
        state,
        folder / "evaluations.csv",
        on_best=keep_best if config.algorithm == "sac" else None,
    )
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
    if config.algorithm == "sac":  # CrossQ's batch-renormalised actor lives in model.zip only
        save_actor_of(model, folder / "policy.pt", policy_metadata(model, warm, guide_policy, run_metadata))
    write_json_atomic(
        folder / "result.json",
        {
            "num_timesteps": int(model.num_timesteps),
            "evaluations": state.evaluations,
            "best_evaluation": best_evaluation(state.evaluations),
            "wall_seconds": state.wall_seconds,
        },
    )
    return TrainResult(model, state, folder, policy)


def policy_metadata(
    model: SAC, warm: WarmStartConfig, guide_policy: Path | None, run_metadata: dict[str, Any] | None
) -> dict[str, Any]:
    """What a policy file of this run records: the steps trained so far, the run's metadata
    and, for a residual agent, its guide and scale (so that the file deploys guide plus
    correction, :class:`tdcr.agents.policy_file.PolicyFile`)."""
    metadata = {"trained_steps": int(model.num_timesteps), **(run_metadata or {})}
    if warm.guide == "residual":
        metadata["residual_of"] = {"guide": str(guide_policy), "scale": warm.residual_scale}
    return metadata
