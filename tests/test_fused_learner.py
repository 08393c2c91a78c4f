"""The fused SAC learner: SB3's update to float rounding, k critic updates at UTD k, the
warm-start hooks on top of it, and resume bit for bit."""

from __future__ import annotations

import functools
import importlib.util
import shutil
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3.common.logger import configure
from stable_baselines3.common.monitor import Monitor

from tdcr.envs import ENV_ID, LocalTask, NarxBackend
from tdcr.errors import TdcrError
from tdcr.policies.policy_file import save_actor_of
from tdcr.policies.setup import RunSpec, assemble
from tdcr.sac.config import SacConfig, SacRun, WarmStartConfig
from tdcr.sac.fused import EAGER, ActionSmoothness, fused_train, squashed_sample
from tdcr.sac.learner import build_model, train_sac
from tdcr.sac.warm_setup import initialise
from tdcr.sysid.synthetic import linear_narx

GOAL = np.array([35.0, -17.5, -180.0])
FILLED = 150
"""Plant steps taken before the compared updates (no update before them)."""
NO_WARM = WarmStartConfig()
BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def local_env() -> gym.Env:
    return Monitor(gym.make(ENV_ID, backend=NarxBackend(linear_narx()), task=LocalTask(GOAL)))


def filled_model(config: SacConfig, warm: WarmStartConfig = NO_WARM):
    """A fresh agent whose replay buffer holds ``FILLED`` random transitions."""
    model = build_model(local_env(), config, warm)
    model.learning_starts = FILLED + 1
    model.learn(FILLED)
    model.set_logger(configure(None, []))
    return model


def every_tensor(model) -> dict[str, torch.Tensor]:
    """Networks, target networks, log α and the optimisers' moments."""
    tensors = {f"policy.{k}": v for k, v in model.policy.state_dict().items()}
    if model.log_ent_coef is not None:
        tensors["log_ent_coef"] = model.log_ent_coef.detach()
    for name in ("actor", "critic"):
        for index, state in getattr(model, name).optimizer.state_dict()["state"].items():
            tensors.update({f"{name}.adam.{index}.{k}": v for k, v in state.items()})
    return tensors


def updated(config: SacConfig, learner: str, steps: int, warm: WarmStartConfig = NO_WARM):
    """``steps`` gradient steps by ``learner`` from one filled state and one random state."""
    model = filled_model(config, warm)
    torch.manual_seed(11)
    np.random.seed(11)
    if learner == "fused":
        fused_train(model, steps, config.batch_size)
    else:
        model.train(steps, config.batch_size)  # TdcrSAC → SB3's SAC.train (learner "sb3")
    return model


@pytest.mark.parametrize(
    ("config", "warm"),
    [
        (SacConfig(seed=1, batch_size=32), WarmStartConfig()),
        (SacConfig(seed=2, batch_size=32, ent_coef=0.05, net_arch=(32, 16)), WarmStartConfig()),
        (SacConfig(seed=3, batch_size=32), WarmStartConfig(critic_dropout=0.1, critic_layer_norm=True)),
    ],
    ids=["auto_alpha", "fixed_alpha", "dropout_layer_norm"],
)
def test_fused_steps_equal_sb3s_sac_update_to_float_rounding(config, warm):
    sb3, fused = updated(config, "sb3", 4, warm), updated(config, "fused", 4, warm)
    expected, got, start = every_tensor(sb3), every_tensor(fused), every_tensor(filled_model(config, warm))
    assert expected.keys() == got.keys()
    assert len(expected) > 20
    for name, value in expected.items():
        torch.testing.assert_close(got[name], value, rtol=1e-5, atol=1e-6, msg=name)
    moved = [name for name, value in start.items() if not torch.equal(value, expected[name])]
    assert len(moved) > 10  # the networks did change in those four steps
    for key in ("train/critic_loss", "train/actor_loss", "train/ent_coef"):
        assert fused.logger.name_to_value[key] == pytest.approx(sb3.logger.name_to_value[key], rel=1e-5)
    assert fused._n_updates == sb3._n_updates == 4


def test_the_squashed_sample_is_sb3s_action_and_log_probability():
    model = filled_model(SacConfig(seed=5))
    observations = torch.as_tensor(model.replay_buffer.observations[:64, 0])
    torch.manual_seed(3)
    expected = model.actor.action_log_prob(observations)
    torch.manual_seed(3)
    action, log_prob = squashed_sample(model.actor, observations)
    torch.testing.assert_close(action, expected[0])
    torch.testing.assert_close(log_prob, expected[1].reshape(-1, 1), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("utd", [1, 3, 7])
def test_utd_k_is_exactly_k_critic_actor_and_alpha_updates_on_k_batches(utd):
    model = filled_model(SacConfig(seed=6, batch_size=16))
    sampled = []
    sample = model.replay_buffer.sample
    model.replay_buffer.sample = lambda n, env=None: sampled.append(n) or sample(n, env=env)
    fused_train(model, utd, 16)
    assert sampled == [16] * utd
    assert model._n_updates == utd
    for optimizer in (model.critic.optimizer, model.actor.optimizer, model.ent_coef_optimizer):
        steps = {float(s["step"]) for s in optimizer.state_dict()["state"].values()}
        assert steps == {float(utd)}


def test_the_target_critics_move_by_tau_towards_the_critics_each_step():
    model = filled_model(SacConfig(seed=7, tau=0.25))
    target_before = [p.detach().clone() for p in model.critic_target.parameters()]
    fused_train(model, 1, 64)
    for before, online, after in zip(
        target_before, model.critic.parameters(), model.critic_target.parameters(), strict=True
    ):
        torch.testing.assert_close(after, 0.75 * before + 0.25 * online.detach())


def test_the_fused_learner_runs_under_the_warm_start_hooks(tmp_path):
    """Critic-only warm-up then SAC with the pull towards the prior, on the fused steps."""
    prior = save_actor_of(build_model(local_env(), SacConfig(seed=8), WarmStartConfig()), tmp_path / "p.pt")
    warm = WarmStartConfig(critic_only_steps=160, prior_regularisation=1.0)
    model = build_model(local_env(), SacConfig(seed=8, learner="fused", learning_starts=100), warm)
    initialise(model, warm, prior)
    model.set_logger(configure(None, []))
    actor_before = [p.detach().clone() for p in model.actor.parameters()]
    model.learn(160)
    assert all(torch.equal(a, b) for a, b in zip(actor_before, model.actor.parameters(), strict=True))
    model.learn(20, reset_num_timesteps=False)
    assert "train/prior_regularisation_loss" in model.logger.name_to_value
    assert model._n_updates == 180 - 100


def test_a_fused_run_is_reproducible_and_resumes_bit_for_bit(tmp_path):
    path = tmp_path / "linear.npz"
    linear_narx().save(path)
    spec = RunSpec(backend="model", model_path=str(path))
    config = SacConfig(seed=4, learning_starts=100, gradient_steps=2, learner="fused")

    def run(folder, resume=False):
        assembled = assemble(spec)
        run = SacRun(config, 300, [0, 300])
        return train_sac(assembled.env, assembled.evaluator, run, folder, checkpoint_every=200, resume=resume)

    whole, again = run(tmp_path / "whole"), run(tmp_path / "again")
    shutil.copytree(tmp_path / "whole" / "checkpoint", tmp_path / "resumed" / "checkpoint")
    shutil.copy(tmp_path / "whole" / "run.json", tmp_path / "resumed" / "run.json")
    resumed = run(tmp_path / "resumed", resume=True)
    assert whole.model._n_updates == resumed.model._n_updates == 2 * (300 - 100)
    assert resumed.model.learner == "fused"
    for other in (again, resumed):
        parameters = other.model.get_parameters()
        for group, tensors in whole.model.get_parameters().items():
            for name, value in tensors.items():
                if isinstance(value, torch.Tensor):
                    assert torch.equal(value, parameters[group][name]), f"{group}.{name}"
        assert other.state.evaluations == whole.state.evaluations


def consecutive_action_change(model) -> float:
    """Mean ‖μ(s) − μ(s')‖ of the deterministic actions over the replay buffer's transitions."""
    size = model.replay_buffer.size()
    observations = torch.as_tensor(model.replay_buffer.observations[:size, 0])
    next_observations = torch.as_tensor(model.replay_buffer.next_observations[:size, 0])
    with torch.no_grad():
        change = model.actor(observations, deterministic=True) - model.actor(
            next_observations, deterministic=True
        )
    return float(change.norm(dim=1).mean())


def test_the_smoothness_penalty_is_the_mean_distance_between_deterministic_actions():
    model = filled_model(SacConfig(seed=9, learner="fused"))
    batch = model.replay_buffer.sample(32)
    temporal = ActionSmoothness(temporal=2.0)
    with torch.no_grad():
        expected = model.actor(batch.observations, deterministic=True) - model.actor(
            batch.next_observations, deterministic=True
        )
        got = temporal.penalty(model.actor, batch.observations, batch.next_observations)
        same = ActionSmoothness(temporal=1.0, spatial=0.0).penalty(
            model.actor, batch.observations, batch.observations
        )
    assert float(got) == pytest.approx(2.0 * float(expected.norm(dim=1).mean()), rel=1e-5)
    assert float(same) == 0.0
    with torch.no_grad():  # a constant actor: every action equal, no penalty however the states differ
        model.actor.mu.weight.zero_()
        spread = ActionSmoothness(temporal=1.0, spatial=1.0, noise=0.5)
        assert float(spread.penalty(model.actor, batch.observations, batch.next_observations)) == 0.0


def test_temporal_smoothness_makes_consecutive_actions_closer():
    """From one filled state, 40 fused steps with λ_T = 5 leave the actor's actions between
    consecutive states closer than the same steps without it."""
    changes = {}
    for weight in (0.0, 5.0):
        model = filled_model(SacConfig(seed=10, batch_size=32, learner="fused"))
        torch.manual_seed(12)
        fused_train(model, 40, 32, ActionSmoothness(temporal=weight))
        changes[weight] = consecutive_action_change(model)
    assert changes[5.0] < 0.5 * changes[0.0]


def test_action_smoothness_needs_the_fused_learner_and_sane_weights():
    with pytest.raises(TdcrError, match="set learner 'fused'"):
        SacConfig(smoothness_temporal=0.1)
    with pytest.raises(TdcrError, match="smoothness_noise > 0"):
        SacConfig(learner="fused", smoothness_spatial=-1.0)
    model = build_model(local_env(), SacConfig(learner="fused", smoothness_spatial=0.3), NO_WARM)
    assert model.smoothness == ActionSmoothness(spatial=0.3, noise=0.02)


def test_the_fused_learner_refuses_crossq():
    with pytest.raises(TdcrError, match="CrossQ runs with learner 'sb3'"):
        SacConfig(algorithm="crossq", learner="fused")
    with pytest.raises(TdcrError, match="learner must be"):
        SacConfig(learner="jax")


@pytest.fixture(scope="module")
def learner_speed():
    """``benchmarks/learner_speed.py`` as a module."""
    spec = importlib.util.spec_from_file_location("learner_speed", BENCHMARKS / "learner_speed.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_benchmarks_flop_count_of_one_update_matches_a_hand_count(learner_speed):
    module = learner_speed
    # 1 observation, 1 action, one hidden unit: actor 1→1→2 is 2·1 + 2·2 = 6 FLOPs, critic
    # 2→1→1 is 2·2 + 2·1 = 6; an update is 4 actor + 12 critic passes (+2 critic in SB3).
    assert module.update_flops(1, 1, (1,), 1) == {"fused": 96, "sb3": 108}
    assert module.update_flops(1, 1, (1,), 256)["fused"] == 256 * 96


def test_the_benchmarks_compiled_steps_equal_the_eager_fused_steps(learner_speed):
    """The benchmark's ``compiled`` column computes the fused update: after four compiled steps
    from one state and one seed, every tensor equals the eager steps' to float rounding (the
    same draws: ``fallback_random``), as the fused steps equal SB3's."""
    config = SacConfig(seed=1, batch_size=32)
    models = {}
    for name, functions in (("eager", EAGER), ("compiled", learner_speed.compiled_functions())):
        models[name] = filled_model(config)
        torch.manual_seed(11)
        np.random.seed(11)
        fused_train(models[name], 4, config.batch_size, functions=functions)
    expected, got = every_tensor(models["eager"]), every_tensor(models["compiled"])
    start = every_tensor(filled_model(config))
    assert expected.keys() == got.keys()
    for name, value in expected.items():
        torch.testing.assert_close(got[name], value, rtol=1e-5, atol=1e-6, msg=name)
    assert sum(not torch.equal(value, expected[name]) for name, value in start.items()) > 10
    for key in ("train/critic_loss", "train/actor_loss", "train/ent_coef"):
        assert models["compiled"].logger.name_to_value[key] == pytest.approx(
            models["eager"].logger.name_to_value[key], rel=1e-5
        )


def test_the_benchmark_says_how_to_install_sbx_when_it_is_missing(learner_speed, monkeypatch):
    monkeypatch.setitem(sys.modules, "sbx", None)  # import sbx → ImportError
    with pytest.raises(SystemExit, match=r"SBX is not installed: .*pip install -c constraints\.txt sbx-rl"):
        learner_speed.sbx_model((8,), 1)


@pytest.mark.parametrize("compiled", [False, True], ids=["eager", "compiled"])
def test_the_benchmarks_one_graph_step_equals_the_fused_step(learner_speed, compiled):
    """The benchmark's ``graph`` column computes the fused update: three of its steps from one
    state and one seed leave the networks, target critics, log α and the Adam moments where
    three fused steps leave them, to float rounding, and the model's actor is written back."""
    config = SacConfig(seed=1, batch_size=32)
    fused, graph = filled_model(config), filled_model(config)
    learner = learner_speed.GraphLearner(graph, compiled=compiled)
    for train in (functools.partial(fused_train, fused), learner.train):
        torch.manual_seed(11)
        np.random.seed(11)
        train(3, config.batch_size)
    state, tensors = learner.state, learner_speed.linear_tensors
    pairs = {
        "actor": (tensors(fused.actor), state["actor"]),
        "written back": (tensors(fused.actor), tensors(graph.actor)),
        "critic": (tensors(fused.critic), state["critic"]),
        "target": (tensors(fused.critic_target), state["target"]),
        "log_alpha": ([fused.log_ent_coef], [state["log_alpha"]]),
    }
    for name in ("actor", "critic"):
        moments = getattr(fused, name).optimizer.state_dict()["state"]
        pairs[f"{name} m"] = ([s["exp_avg"] for s in moments.values()], state[f"{name}_m"])
        pairs[f"{name} v"] = ([s["exp_avg_sq"] for s in moments.values()], state[f"{name}_v"])
    for name, (expected, got) in pairs.items():
        assert len(expected) == len(got) > 0, name
        for want, have in zip(expected, got, strict=True):
            torch.testing.assert_close(have.detach(), want.detach(), rtol=1e-5, atol=1e-6, msg=name)
    assert not torch.equal(tensors(fused.actor)[0], tensors(filled_model(config).actor)[0])
    assert graph._n_updates == fused._n_updates == 3
