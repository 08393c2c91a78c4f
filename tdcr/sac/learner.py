"""SAC on the plant: the SB3 subclass with the warm-start hooks, the agent factory, and the
training loop with evaluation on a schedule, checkpoints, resume and a progress bar.

The loop's parts live beside it: :mod:`tdcr.sac.callbacks` (evaluation, progress),
:mod:`tdcr.sac.checkpoint` (checkpoints resumed without unpickling) and
:mod:`tdcr.sac.warm_setup` (the warm start of a fresh agent, the guide, the deployed policy).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3 import SAC
from stable_baselines3.common.callbacks import CallbackList
from stable_baselines3.common.logger import configure

from tdcr.envs.evaluation import Policy
from tdcr.errors import TdcrError
from tdcr.io import write_json_atomic
from tdcr.policies.guides import JumpStart
from tdcr.policies.policy_file import (
    PolicyFile,
    check_controller,
    load_controller,
    mean_action,
    save_actor_of,
)
from tdcr.sac.callbacks import (
    EvaluationCallback,
    Evaluator,
    ProgressCallback,
    TrainState,
    best_evaluation,
)
from tdcr.sac.checkpoint import CheckpointCallback, complete_checkpoint
from tdcr.sac.config import SacConfig, SacRun, WarmStartConfig
from tdcr.sac.critics import RegularisedCriticPolicy, critic_update
from tdcr.sac.fused import NO_SMOOTHNESS, ActionSmoothness, ActorTerms, fused_train
from tdcr.sac.replay import MixedReplayBuffer, load_prior
from tdcr.sac.warm_setup import (
    NoCorrection,
    attach_prior_policy,
    deployed_policy,
    initialise,
    policy_metadata,
    wrap_with_guide,
)


class TdcrSAC(SAC):
    """SB3 SAC with five additions, all off by default:

    * ``policy_warmup``: act with the (warm-started) policy before ``learning_starts``
      instead of uniformly at random;
    * ``critic_only_steps``: until that many plant steps, updates train the critics only;
    * an ``info["guide_action"]`` (from :class:`tdcr.policies.guides.JumpStart`) replaces the
      agent's own action in the replay buffer: the transition that really happened is stored;
    * ``prior_regularisation`` β with ``prior_policy`` μ₀ (set after construction, not saved):
      after each ``train()`` call (once per plant step, whatever the UTD: at UTD 4 one pull
      per four actor steps), one actor step on β·‖μ(s) − μ₀(s)‖² over a replay batch; or,
      with ``prior_pull="update"`` (fused learner), the term in every actor update's loss;
      β falls linearly to 0 over ``prior_anneal_steps`` plant steps if that is set;
    * ``learner="fused"``: the gradient steps by :func:`tdcr.sac.fused.fused_train`, with
      the ``smoothness`` terms (CAPS) in the actor's loss if any.
    """

    def __init__(
        self,
        *args,
        policy_warmup: bool = False,
        critic_only_steps: int = 0,
        prior_regularisation: float = 0.0,
        learner: str = "sb3",
        prior_pull: str = "plant_step",
        prior_anneal_steps: int = 0,
        smoothness: ActionSmoothness = NO_SMOOTHNESS,
        **kwargs,
    ) -> None:
        if prior_pull == "update" and learner != "fused":
            raise TdcrError(
                "prior_pull 'update' puts the pull in the fused learner's actor loss: set learner 'fused'"
            )
        self.learner = learner
        self.smoothness = smoothness
        self.prior_pull = prior_pull
        self.prior_anneal_steps = prior_anneal_steps
        self.policy_warmup = policy_warmup
        self.critic_only_steps = critic_only_steps
        self.prior_regularisation = prior_regularisation
        self.prior_policy: PolicyFile | NoCorrection | None = None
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
            if self.learner == "fused":
                fused_train(self, gradient_steps, batch_size, self._actor_terms())
            else:
                super().train(gradient_steps, batch_size)
            if self.prior_pull == "plant_step" and self.prior_weight() > 0:
                self._regularise_towards_prior(batch_size)
            return
        self.policy.set_training_mode(True)
        losses = [
            critic_update(self, self.replay_buffer.sample(batch_size, env=self._vec_normalize_env))
            for _ in range(gradient_steps)
        ]
        self._n_updates += gradient_steps
        self.logger.record("train/critic_loss", float(np.mean(losses)))

    def prior_weight(self) -> float:
        """β now: ``prior_regularisation``, falling linearly to 0 over ``prior_anneal_steps``
        plant steps if that is set; 0 without a prior policy."""
        if self.prior_policy is None or not self.prior_regularisation:
            return 0.0
        if not self.prior_anneal_steps:
            return self.prior_regularisation
        return self.prior_regularisation * max(0.0, 1.0 - self.num_timesteps / self.prior_anneal_steps)

    def _prior_distance(self, actor, observations):
        """E‖μ(s) − μ₀(s)‖² over a batch of observations (differentiable in ``actor``)."""
        mean = mean_action(actor, actor.extract_features(observations, actor.features_extractor))
        return ((mean - self.prior_policy.mean_actions(observations)) ** 2).sum(1).mean()

    def _actor_terms(self) -> ActorTerms | None:
        """The fused learner's extra actor loss: CAPS smoothness and, with ``prior_pull="update"``,
        the pull towards the prior at today's β; None if neither applies."""
        weight = self.prior_weight() if self.prior_pull == "update" else 0.0
        if not self.smoothness.active and not weight:
            return None

        def terms(actor, batch):
            loss = self.smoothness(actor, batch) if self.smoothness.active else 0.0
            return loss + weight * self._prior_distance(actor, batch.observations) if weight else loss

        return terms

    def _regularise_towards_prior(self, batch_size: int) -> None:
        observations = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env).observations
        loss = self.prior_weight() * self._prior_distance(self.actor, observations)
        self.actor.optimizer.zero_grad()
        loss.backward()
        self.actor.optimizer.step()
        self.logger.record("train/prior_regularisation_loss", float(loss.detach()))


BEST_POLICY = "best_policy.pt"
"""The best evaluated policy of a run, beside the final ``policy.pt`` (same format)."""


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
        prior_pull=warm.prior_pull,
        prior_anneal_steps=warm.prior_anneal_steps,
        smoothness=ActionSmoothness(
            config.smoothness_temporal, config.smoothness_spatial, config.smoothness_noise
        ),
        **kwargs,
    )


def resume_model(
    checkpoint: Path, env, config: SacConfig, warm: WarmStartConfig, init_policy: Path | None
) -> tuple[SAC, list[dict[str, Any]]]:
    """The agent checkpointed in ``checkpoint``, set to continue on ``env``, and the run's
    evaluations so far."""
    complete = complete_checkpoint(checkpoint.parent)
    if complete is None:
        raise FileNotFoundError(f"{checkpoint / 'state.json'}: no complete checkpoint to resume from")
    model, state = CheckpointCallback.load(complete, env, build_model(env, config, warm))
    if isinstance(env, JumpStart):
        env.total_steps = int(model.num_timesteps)
    attach_prior_policy(model, warm, init_policy)
    return model, state["evaluations"]


def start_model(
    folder: Path,
    env,
    config: SacConfig,
    warm: WarmStartConfig,
    init_policy: Path | None,
    record: dict[str, Any],
    run_metadata: dict[str, Any],
) -> SAC:
    """A fresh, warm-started agent in a new run ``folder``, whose ``run.json`` is ``record``,
    what the warm start did and ``run_metadata``."""
    if (folder / "model.zip").exists() or complete_checkpoint(folder) is not None:
        raise FileExistsError(
            f"{folder} already holds a run; pass --resume to continue it or choose another --out"
        )
    folder.mkdir(parents=True, exist_ok=True)
    model = build_model(env, config, warm)
    initialised = initialise(model, warm, init_policy)
    write_json_atomic(folder / "run.json", {**record, **initialised, **run_metadata})
    return model


def train_sac(
    env,
    evaluator: Evaluator,
    run: SacRun,
    folder: Path,
    checkpoint_every: int = 2000,
    resume: bool = False,
    progress: bool = False,
    run_metadata: dict[str, Any] | None = None,
) -> TrainResult:
    """Train (or resume) the SAC ``run`` on ``env``, evaluated by ``evaluator`` on its schedule.

    ``run.warm`` adds the warm-start techniques of :class:`WarmStartConfig`; ``run.guide`` is
    the policy file its residual or jump-start guide runs. ``folder`` receives ``run.json``
    (the resolved config), ``evaluations.csv``, TensorBoard and CSV logs, ``checkpoint/``
    (every ``checkpoint_every`` steps), ``best_policy.pt`` (rewritten atomically whenever an
    evaluation's return beats the run's best so far; its metadata's ``best_evaluation`` says
    which) and at the end ``model.zip`` and ``policy.pt`` (policy files: SAC only, a CrossQ
    actor has batch renormalisation, which policy files do not describe).
    """
    folder = Path(folder)
    checkpoint = folder / "checkpoint"
    state = TrainState()
    config, warm, schedule, guide_policy = run.sac, run.warm, run.schedule, run.guide
    guide = load_controller(guide_policy) if guide_policy else None
    if guide is not None:  # before the run folder is made
        check_controller(guide, env, str(guide_policy))
    if warm.prior_data:  # before the run folder is made, as the replay buffer will read them
        load_prior(warm.prior_data, int(env.observation_space.shape[0]), int(env.action_space.shape[0]))
    env = wrap_with_guide(env, warm, guide)
    if resume:
        model, state.evaluations = resume_model(checkpoint, env, config, warm, run.init_policy)
    else:
        model = start_model(folder, env, config, warm, run.init_policy, run.record(), run_metadata or {})
    model.set_logger(configure(str(folder / "logs"), ["csv", "tensorboard"]))
    # An MPC guide has a state (warm start, disturbance estimate): the evaluations get their own.
    policy = deployed_policy(model, warm, load_controller(guide_policy) if guide_policy else None)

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
            ProgressCallback(run.total_steps, state, progress),
        ]
    )
    started = time.perf_counter()
    if not resume and 0 in schedule:
        evaluation.init_callback(model)
        evaluation.pending.remove(0)
        evaluation.evaluate_now()
    remaining = run.total_steps - model.num_timesteps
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
