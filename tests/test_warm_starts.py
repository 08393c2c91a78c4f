"""Warm starts beyond the thesis: mixed replay, regularised and pretrained critics, guides,
prior regularisation, randomised models, and every study arm end to end on a tiny budget."""

from __future__ import annotations

import json
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env as gym_check_env
from scipy.stats import chisquare
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from stable_baselines3.common.logger import configure
from stable_baselines3.common.monitor import Monitor

from tdcr.envs import ENV_ID, LocalTask, NarxBackend, RandomisedNarxBackend, ReachEnv
from tdcr.errors import TdcrError
from tdcr.experiments.statistics import fewer_steps_factor
from tdcr.experiments.study import Arm, StudyConfig, run_study, trial_specs
from tdcr.policies.demonstrations import TransitionRecorder
from tdcr.policies.guides import JumpStart, ResidualAction
from tdcr.policies.policy_file import PolicyFile, save_actor_of
from tdcr.policies.setup import RunSpec, make_backend
from tdcr.sac.config import SacConfig, WarmStartConfig
from tdcr.sac.critics import RegularisedCriticPolicy, pretrain_critic
from tdcr.sac.learner import TdcrSAC, build_model
from tdcr.sac.replay import MixedReplayBuffer
from tdcr.sac.warm_setup import deployed_policy, initialise, set_action_std
from tdcr.sysid.synthetic import linear_narx

GOAL = np.array([35.0, -17.5, -180.0])
OBSERVATION_SIZE = 90


def local_env():
    return Monitor(gym.make(ENV_ID, backend=NarxBackend(linear_narx()), task=LocalTask(GOAL)))


def write_prior(path, rows: int, reward: float, action: float = 0.5):
    """A prior dataset whose rows are told apart by their observation's first entry (= row
    index / rows) and whose rewards are all ``reward``."""
    recorder = TransitionRecorder()
    for k in range(rows):
        observation = np.full(OBSERVATION_SIZE, 0.5, dtype=np.float32)
        observation[0] = k / rows
        info = {"position_mm": np.zeros(3)}
        recorder.add(0, k, observation, np.full(2, action), reward, observation, info, k == rows - 1)
    recorder.demonstrations().to_parquet(path, {"test": True})
    return path


@pytest.fixture
def student(tmp_path):
    model = TdcrSAC("MlpPolicy", local_env(), **SacConfig(seed=3).sb3_kwargs())
    return save_actor_of(model, tmp_path / "student.pt")


# --- mixed replay ------------------------------------------------------------------------------
def test_mixed_buffer_draws_the_configured_share_from_each_source_uniformly(tmp_path):
    env = local_env()
    rows = 40
    prior = write_prior(tmp_path / "prior.parquet", rows, reward=1.0)
    buffer = MixedReplayBuffer(
        1000, env.observation_space, env.action_space, "cpu", prior_paths=(str(prior),), prior_fraction=0.25
    )
    batch = buffer.sample(64)
    assert torch.all(batch.rewards == 1.0), "before any online data, every sample is prior"
    online = np.full(OBSERVATION_SIZE, 0.5, dtype=np.float32)
    for _ in range(100):
        buffer.add(online, online, np.zeros(2), np.array([-1.0]), np.array([False]), [{}])
    np.random.seed(0)
    draws, prior_rows = 400, []
    for _ in range(draws):
        batch = buffer.sample(64)
        is_prior = batch.rewards[:, 0] == 1.0
        assert int(is_prior.sum()) == 16, "round(0.25 * 64) prior samples in every batch"
        prior_rows.append(np.round(batch.observations[is_prior, 0].numpy() * rows).astype(int))
    counts = np.bincount(np.concatenate(prior_rows), minlength=rows)
    assert chisquare(counts).pvalue > 0.001, "prior rows are drawn uniformly"


def test_prior_of_another_observation_size_is_refused(tmp_path):
    env = local_env()
    recorder = TransitionRecorder()
    recorder.add(0, 0, np.zeros(5), np.zeros(2), 0.0, np.zeros(5), {"position_mm": np.zeros(3)}, True)
    path = tmp_path / "small.parquet"
    recorder.demonstrations().to_parquet(path, {})
    with pytest.raises(ValueError, match="observations of size 5"):
        MixedReplayBuffer(10, env.observation_space, env.action_space, "cpu", prior_paths=(str(path),))


# --- critics -----------------------------------------------------------------------------------
def test_regularised_critics_have_dropout_and_layer_norm_and_the_actor_still_warm_starts(student):
    warm = WarmStartConfig(critic_layer_norm=True, critic_dropout=0.01)
    model = build_model(local_env(), SacConfig(seed=0), warm)
    assert isinstance(model.policy, RegularisedCriticPolicy)
    for network in (model.critic.qf0, model.critic.qf1, model.critic_target.qf0):
        kinds = [type(layer) for layer in network]
        assert kinds.count(torch.nn.LayerNorm) == 2 and kinds.count(torch.nn.Dropout) == 2
    initialise(model, warm, student)
    observation = model.observation_space.sample()
    np.testing.assert_allclose(
        model.predict(observation, deterministic=True)[0], PolicyFile(student)(observation), atol=1e-6
    )


def test_critic_pretraining_learns_the_discounted_value_of_a_constant_reward(tmp_path):
    # Reward −1 forever, γ = 0.5, α ≈ 0: Q = −1 / (1 − γ) = −2 at every state and action.
    prior = write_prior(tmp_path / "prior.parquet", 64, reward=-1.0)
    warm = WarmStartConfig(prior_data=(str(prior),), critic_pretrain_steps=400)
    config = SacConfig(seed=0, gamma=0.5, ent_coef=1e-9, learning_rate=3e-3, tau=0.2)
    model = build_model(local_env(), config, warm)
    actor_before = {k: v.clone() for k, v in model.actor.state_dict().items()}
    done = initialise(model, warm, None)
    batch = model.replay_buffer.prior.sample(64)
    with torch.no_grad():
        q_values = torch.cat(model.critic(batch.observations, batch.actions), dim=1)
    np.testing.assert_allclose(q_values.numpy(), -2.0, atol=0.1)
    assert done["critic_pretraining"]["last_loss"] < 0.01 * done["critic_pretraining"]["first_loss"]
    for name, tensor in model.actor.state_dict().items():
        assert torch.equal(tensor, actor_before[name]), f"critic pretraining changed the actor ({name})"


def test_pretrain_critic_refuses_nothing_to_learn_from():
    with pytest.raises(ValueError, match="needs prior_data"):
        WarmStartConfig(critic_pretrain_steps=10)
    with pytest.raises(ValueError, match="corrections"):
        WarmStartConfig(guide="residual", prior_data=("x.parquet",))


def test_critic_only_steps_leave_the_actor_unchanged_while_critics_learn(tmp_path):
    config = SacConfig(seed=1, learning_starts=50)
    model = build_model(local_env(), config, WarmStartConfig(critic_only_steps=120))
    actor_before = {k: v.clone() for k, v in model.actor.state_dict().items()}
    critic_before = {k: v.clone() for k, v in model.critic.state_dict().items()}
    model.learn(120)
    assert all(torch.equal(v, actor_before[k]) for k, v in model.actor.state_dict().items())
    assert not all(torch.equal(v, critic_before[k]) for k, v in model.critic.state_dict().items())
    model.learn(10, reset_num_timesteps=False)
    assert not all(torch.equal(v, actor_before[k]) for k, v in model.actor.state_dict().items())


def test_pretrain_critic_returns_the_td_loss_of_each_step_it_takes(tmp_path):
    # One transition repeated: every batch is the same, so the first loss can be derived from
    # the initial critics: ½ Σ_i mean (Q_i(s, a) − (r + γ (min_j Q'_j(s', a') − α log π(a'|s'))))².
    prior = write_prior(tmp_path / "prior.parquet", 1, reward=-1.0)
    model = build_model(local_env(), SacConfig(seed=0, gamma=0.5), WarmStartConfig(prior_data=(str(prior),)))
    batch = model.replay_buffer.prior.sample(8)
    torch.manual_seed(1)
    with torch.no_grad():
        next_action, log_prob = model.actor.action_log_prob(batch.next_observations)
        next_q = torch.min(*model.critic_target(batch.next_observations, next_action))
        alpha = torch.exp(model.log_ent_coef.detach())
        target = -1.0 + 0.5 * (next_q - alpha * log_prob.reshape(-1, 1))
        expected = sum(
            0.5 * float(((q - target) ** 2).mean()) for q in model.critic(batch.observations, batch.actions)
        )
    torch.manual_seed(1)
    losses = pretrain_critic(model, model.replay_buffer.prior, 7, 8)
    assert losses[0] == pytest.approx(expected, rel=1e-5)
    steps = {int(state["step"]) for state in model.critic.optimizer.state.values()}
    assert steps == {7} and len(losses) == 7  # one critic update per returned loss
    assert losses[-1] < losses[0]


# --- actor initialisation ----------------------------------------------------------------------
def test_initial_action_std_sets_the_exploration_spread(student):
    model = build_model(local_env(), SacConfig(seed=0), WarmStartConfig(initial_action_std=0.1))
    initialise(model, WarmStartConfig(initial_action_std=0.1), student)
    observations = torch.as_tensor(np.stack([model.observation_space.sample() for _ in range(8)]))
    _, log_std, _ = model.actor.get_action_dist_params(observations)
    np.testing.assert_allclose(log_std.detach().numpy(), np.log(0.1), atol=1e-6)
    set_action_std(model.actor, 0.5)
    _, log_std, _ = model.actor.get_action_dist_params(observations)
    np.testing.assert_allclose(log_std.detach().numpy(), np.log(0.5), atol=1e-6)


def test_the_prior_pull_anneals_linearly_to_zero(student):
    warm = WarmStartConfig(prior_regularisation=2.0, prior_anneal_steps=1000)
    model = build_model(local_env(), SacConfig(seed=0), warm)
    assert model.prior_weight() == 0.0  # no prior policy yet
    initialise(model, warm, student)
    weights = []
    for step in (0, 250, 1000, 2000):
        model.num_timesteps = step
        weights.append(model.prior_weight())
    assert weights == pytest.approx([2.0, 1.5, 0.0, 0.0])


def test_the_pull_per_update_is_a_term_of_each_fused_actor_loss(student, tmp_path):
    """With ``prior_pull="update"`` the fused actor loss gains β·E‖μ(s) − μ₀(s)‖² (checked against
    the deployed actions of agent and prior file), and no extra actor step is taken."""
    warm = WarmStartConfig(prior_regularisation=3.0, prior_pull="update")
    with pytest.raises(TdcrError, match="set learner 'fused'"):
        build_model(local_env(), SacConfig(seed=0), warm)
    model = build_model(local_env(), SacConfig(seed=0, learner="fused"), warm)
    initialise(model, warm, student)
    with torch.no_grad():
        for parameter in model.actor.mu.parameters():
            parameter.add_(0.3)
    observation = np.stack([model.observation_space.sample() for _ in range(64)])
    for row in observation:
        model.replay_buffer.add(row, row, np.zeros(2), np.zeros(1), np.array([False]), [{}])
    batch = model.replay_buffer.sample(64)
    ours = model.predict(batch.observations.numpy(), deterministic=True)[0]
    prior = np.stack([PolicyFile(student)(o) for o in batch.observations.numpy()])
    with torch.no_grad():
        term = float(model._actor_terms()(model.actor, batch))
    assert term == pytest.approx(3.0 * float(((ours - prior) ** 2).sum(1).mean()), rel=1e-4)
    model.set_logger(configure(str(tmp_path / "logs"), ["csv"]))
    model._regularise_towards_prior = lambda batch_size: pytest.fail("no extra actor step per plant step")
    model.num_timesteps = 1
    model.train(2, 32)
    assert model._n_updates == 2


def test_prior_regularisation_pulls_the_actor_back_to_the_prior(student, tmp_path):
    warm = WarmStartConfig(prior_regularisation=10.0)
    model = build_model(local_env(), SacConfig(seed=0, learning_rate=1e-2), warm)
    initialise(model, warm, student)
    with torch.no_grad():  # move the actor away from the prior
        for parameter in model.actor.mu.parameters():
            parameter.add_(0.5)
    observation = np.stack([model.observation_space.sample() for _ in range(256)])
    prior = PolicyFile(student)

    def distance() -> float:
        ours = model.predict(observation, deterministic=True)[0]
        return float(np.abs(ours - np.stack([prior(o) for o in observation])).mean())

    for row in observation:
        model.replay_buffer.add(row, row, np.zeros(2), np.zeros(1), np.array([False]), [{}])
    model.set_logger(configure(str(tmp_path / "logs"), ["csv"]))
    before = distance()
    for _ in range(100):
        model._regularise_towards_prior(64)
    assert distance() < 0.3 * before


def test_a_residual_agent_without_an_initial_actor_is_pulled_towards_no_correction(student, tmp_path):
    warm = WarmStartConfig(guide="residual", residual_scale=0.1, prior_regularisation=10.0)
    env = ResidualAction(local_env(), PolicyFile(student), 0.1)
    model = build_model(env, SacConfig(seed=0, learning_rate=1e-2), warm)
    initialise(model, warm, None)
    with torch.no_grad():  # a correction of tanh(0.5) ≈ 0.46 everywhere
        model.actor.mu.bias.fill_(0.5)
    observation = np.stack([model.observation_space.sample() for _ in range(256)])
    for row in observation:
        model.replay_buffer.add(row, row, np.zeros(2), np.zeros(1), np.array([False]), [{}])
    model.set_logger(configure(str(tmp_path / "logs"), ["csv"]))

    def correction() -> float:
        return float(np.abs(model.predict(observation, deterministic=True)[0]).mean())

    before = correction()
    assert before > 0.4
    for _ in range(100):
        model._regularise_towards_prior(64)
    assert correction() < 0.3 * before
    with pytest.raises(TdcrError, match="needs a warm-start policy \\(init\\) or a residual guide"):
        initialise(
            build_model(local_env(), SacConfig(seed=0), WarmStartConfig(prior_regularisation=1.0)),
            WarmStartConfig(prior_regularisation=1.0),
            None,
        )


# --- guides ------------------------------------------------------------------------------------
def test_residual_and_jump_start_wrappers_pass_the_env_checkers(student):
    guide = PolicyFile(student)

    def plain() -> ReachEnv:
        return ReachEnv(NarxBackend(linear_narx()), LocalTask(GOAL))

    for env in (ResidualAction(plain(), guide, 0.1), JumpStart(plain(), guide, 150, 1000)):
        gym_check_env(env, skip_render_check=True)
        sb3_check_env(env, warn=False)


def test_residual_agent_starts_as_its_guide_and_deploys_guide_plus_correction(student):
    warm = WarmStartConfig(guide="residual", residual_scale=0.1)
    guide = PolicyFile(student)
    env = ResidualAction(local_env(), guide, 0.1)
    model = build_model(env, SacConfig(seed=2), warm)
    initialise(model, warm, None)
    policy = deployed_policy(model, warm, guide)
    observation, _ = env.reset(seed=0)
    np.testing.assert_allclose(policy(observation), guide(observation), atol=1e-7)
    # the executed action is guide + 0.1 · residual, clipped
    base = guide(observation)
    env.step(np.array([1.0, -1.0], dtype=np.float32))
    expected = np.clip(base + 0.1 * np.array([1.0, -1.0]), -1, 1)
    np.testing.assert_allclose(env.unwrapped._action, expected, atol=1e-6)


def test_jump_start_handover_shrinks_and_the_buffer_stores_what_was_executed(student):
    guide = PolicyFile(student)
    env = JumpStart(local_env(), guide, steps=150, until=1000)
    assert env.handover() == 150
    env.total_steps = 500
    assert env.handover() == 75
    env.total_steps = 1000
    assert env.handover() == 0
    env.total_steps = 0
    model = TdcrSAC("MlpPolicy", env, **SacConfig(seed=0, learning_starts=400).sb3_kwargs())
    model.learn(200)  # one episode: the guide acted for its first 150 steps
    actions = model.replay_buffer.actions[:200, 0]
    observations = model.replay_buffer.observations[:200, 0]
    guided = np.stack([guide(o) for o in observations[:150]])
    np.testing.assert_allclose(actions[:150], guided, atol=1e-6)
    assert not np.allclose(actions[150:], np.stack([guide(o) for o in observations[150:]]), atol=1e-3)


# --- randomised model backend --------------------------------------------------------------------
def test_randomised_backend_draws_members_delays_and_gains_within_their_ranges():
    members = [NarxBackend(linear_narx()), NarxBackend(linear_narx())]
    backend = RandomisedNarxBackend(members, 2, 0.1, np.random.default_rng(0))
    seen_members, delays, gains = set(), set(), []
    for _ in range(60):
        backend.reset(None)
        seen_members.add(id(backend.member))
        delays.add(backend.member.action_delay_steps)
        gains.append(backend.gain)
    assert len(seen_members) == 2 and delays == {0, 1, 2}
    assert 0.9 <= min(gains) < 0.95 and 1.05 < max(gains) <= 1.1


def test_randomised_backend_without_spread_equals_the_plain_model():
    plain = NarxBackend(linear_narx())
    randomised = RandomisedNarxBackend([NarxBackend(linear_narx())], 0, 0.0, np.random.default_rng(1))
    np.testing.assert_allclose(randomised.reset(None).position_mm, plain.reset(None).position_mm)
    for command in np.random.default_rng(2).uniform(-8, 8, size=(50, 2)):
        np.testing.assert_allclose(randomised.step(command).position_mm, plain.step(command).position_mm)


def test_run_spec_builds_the_randomised_backend_from_an_ensemble(tmp_path):
    paths = []
    for k in range(2):
        paths.append(str(tmp_path / f"m{k}.npz"))
        linear_narx().save(tmp_path / f"m{k}.npz")
    spec = RunSpec(backend="model", model_path=paths[0], ensemble_paths=(paths[1],), randomise_delay_steps=1)
    backend = make_backend(spec)
    assert isinstance(backend, RandomisedNarxBackend) and len(backend.members) == 2


# --- study arms --------------------------------------------------------------------------------
def test_arms_round_trip_and_accept_the_thesis_shorthand():
    arm = Arm(init=("a.pt",), warm=WarmStartConfig(prior_regularisation=1.0), sac={"gradient_steps": 4})
    assert Arm.from_value(json.loads(json.dumps(arm.to_dict()))) == arm
    assert Arm.from_value(None) == Arm()
    assert Arm.from_value(["a.pt", "b.pt"]).init == ("a.pt", "b.pt")
    with pytest.raises(ValueError, match="unknown arm key"):
        Arm.from_value({"int": ["a.pt"]})
    with pytest.raises(ValueError, match="unknown warm-start config key"):
        Arm.from_value({"warm": {"prior_fraktion": 0.5}})


def test_trial_specs_apply_arm_overrides_per_seed(tmp_path):
    config = StudyConfig(
        arms={"a": Arm(guide=("g.pt",), sac={"gradient_steps": 3}, spec={"motion_penalty": 0.5})}, seeds=2
    )
    trials = trial_specs(config, tmp_path)
    assert [t["guide"] for t in trials] == ["g.pt", "g.pt"]
    assert {t["sac"]["gradient_steps"] for t in trials} == {3}
    assert {t["spec"]["motion_penalty"] for t in trials} == {0.5}
    with pytest.raises(ValueError, match="2 policy files for 3 seeds"):
        trial_specs(StudyConfig(arms={"b": ["x.pt", "y.pt"]}, seeds=3), tmp_path)


def test_fewer_steps_factor():
    assert fewer_steps_factor(6000.0, 1200.0) == 5.0
    assert fewer_steps_factor(6000.0, 0.0) == 30.0  # at least one episode
    assert fewer_steps_factor("> 8000", 400.0) == "> 20"
    assert fewer_steps_factor(4000.0, "> 8000") is None


def test_every_arm_runs_a_tiny_budget_end_to_end(tmp_path, student):
    model = tmp_path / "linear.npz"
    linear_narx().save(model)
    prior = write_prior(tmp_path / "prior.parquet", 50, reward=-0.5)
    low = {"ent_coef": "auto_0.001", "policy_warmup": True, "learning_starts": 100}
    arms = {
        "random": Arm(),
        "student": Arm(init=(str(student),)),
        "rlpd": Arm(
            init=(str(student),),
            warm=WarmStartConfig(prior_data=(str(prior),), critic_layer_norm=True, initial_action_std=0.1),
            sac={**low, "gradient_steps": 2},
        ),
        "critic": Arm(
            init=(str(student),),
            warm=WarmStartConfig(prior_data=(str(prior),), critic_pretrain_steps=20, critic_only_steps=250),
            sac=low,
        ),
        "regularised": Arm(init=(str(student),), warm=WarmStartConfig(prior_regularisation=1.0), sac=low),
        "residual": Arm(guide=(str(student),), warm=WarmStartConfig(guide="residual")),
        "jump_start": Arm(
            guide=(str(student),), warm=WarmStartConfig(guide="jump_start", jump_start_until=300)
        ),
        "droq": Arm(
            warm=WarmStartConfig(critic_dropout=0.01, critic_layer_norm=True), sac={"gradient_steps": 2}
        ),
        "crossq": Arm(sac={"algorithm": "crossq"}),
        "shaped": Arm(spec={"motion_penalty": 0.5, "action_penalty": 0.1}),
    }
    spec = RunSpec(backend="model", model_path=str(model), task="local", goal_mm=tuple(GOAL))
    config = StudyConfig(arms=arms, seeds=1, episodes=2, evaluations=2, spec=spec)
    result = run_study(config, tmp_path / "study", workers=2, progress=False)
    assert set(result["arms"]) == set(arms)
    for name in arms:
        trial = json.loads((tmp_path / "study" / "trials" / f"{name}-seed0" / "trial.json").read_text())
        assert trial["steps"] == 400 and [e["step"] for e in trial["evaluations"]] == [0, 400]
        assert np.isfinite(trial["final_rollout"]["rms_error_mm"])
    # warm starts that keep the actor begin where the student is; random and residual differ
    scores = {name: result["curves"][name]["scores_mm"][0][0] for name in arms}
    for name in ("rlpd", "critic", "regularised"):
        assert scores[name] == pytest.approx(scores["student"], abs=1e-9), name
    # the residual runs the guide through the policy file (float32 rounding of the same net)
    assert scores["residual"] == pytest.approx(scores["student"], abs=1e-4)
    assert scores["random"] != pytest.approx(scores["student"], abs=1e-3)
    run = json.loads((tmp_path / "study" / "trials" / "critic-seed0" / "run.json").read_text())
    assert run["critic_pretraining"]["steps"] == 20


# --- command line ------------------------------------------------------------------------------
def test_train_with_a_warm_start_file_records_it_and_bad_files_get_one_line(tmp_path, capsys, student):
    from tdcr.cli import main

    model = tmp_path / "linear.npz"
    linear_narx().save(model)
    warm = tmp_path / "warm.json"
    warm.write_text(json.dumps({"guide": "residual", "residual_scale": 0.2, "initial_action_std": 0.1}))
    out = tmp_path / "run"
    common = ["train", "--backend", "model", "--model", str(model), "--steps", "200", "--evaluations", "2"]
    args = [*common, "--warm-start", str(warm), "--guide", str(student), "--out", str(out), "--json"]
    assert main(args) == 0
    run = json.loads((out / "run.json").read_text())
    assert run["warm_start"]["residual_scale"] == 0.2 and run["guide"] == str(student)
    assert json.loads(capsys.readouterr().out)["steps"] == 200
    warm.write_text(json.dumps({"residual_scal": 0.2}))
    assert main([*common, "--warm-start", str(warm), "--out", str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "residual_scal" in err
    warm.write_text(json.dumps({"guide": "residual"}))  # a guide mode without a guide file
    assert main([*common, "--warm-start", str(warm), "--out", str(tmp_path / "bad2")]) == 2
    assert "needs a guide policy file" in capsys.readouterr().err


def test_study_arms_file_errors_name_the_file(tmp_path, capsys):
    from tdcr.cli import main

    arms = tmp_path / "arms.json"
    arms.write_text("[1, 2]")
    assert main(["study", "sample-complexity", "--arms", str(arms), "--out", str(tmp_path / "s")]) == 2
    assert str(arms) in capsys.readouterr().err
    arms.write_text(json.dumps({"x": {"warm": {"prior_fraction": 2}}}))
    assert main(["study", "sample-complexity", "--arms", str(arms), "--out", str(tmp_path / "s")]) == 2
    err = capsys.readouterr().err
    assert str(arms) in err and "prior_fraction" in err


def test_residual_deploys_guide_plus_scaled_correction_also_from_its_policy_file(student, tmp_path):
    warm = WarmStartConfig(guide="residual", residual_scale=0.1)
    guide = PolicyFile(student)
    model = build_model(ResidualAction(local_env(), guide, 0.1), SacConfig(seed=2), warm)
    initialise(model, warm, None)
    with torch.no_grad():  # a non-zero correction
        model.actor.mu.bias.fill_(0.7)
    policy = deployed_policy(model, warm, guide)
    observation = model.observation_space.sample()
    correction = model.predict(observation, deterministic=True)[0]
    assert np.all(np.abs(correction) > 0.1)
    expected = np.clip(guide(observation) + 0.1 * correction, -1, 1)
    np.testing.assert_allclose(policy(observation), expected, atol=1e-6)
    path = save_actor_of(
        model, tmp_path / "policy.pt", {"residual_of": {"guide": str(student), "scale": 0.1}}
    )
    np.testing.assert_allclose(PolicyFile(path)(observation), expected, atol=1e-6)


def test_training_pulls_towards_the_prior_once_per_plant_step(student):
    warm = WarmStartConfig(prior_regularisation=1.0)
    model = build_model(local_env(), SacConfig(seed=0, learning_starts=50, gradient_steps=2), warm)
    initialise(model, warm, student)
    calls = []
    pull = model._regularise_towards_prior
    model._regularise_towards_prior = lambda batch_size: calls.append(batch_size) or pull(batch_size)
    model.learn(80)
    assert len(calls) == 80 - 50 and set(calls) == {64}


def test_randomised_backend_scales_the_start_and_targets_come_from_the_nominal_model(tmp_path):
    gain = 1.08
    members = [NarxBackend(linear_narx()), NarxBackend(linear_narx())]
    backend = RandomisedNarxBackend(members, 0, 0.1, np.random.default_rng(0))
    start = np.array([4.0, -4.0])
    while abs(backend.gain - gain) > 0.02:  # draw until the gain is well away from 1
        backend.reset(start)
    held = backend.step(start).position_mm  # holding the start command: no jump
    np.testing.assert_allclose(held, members[0].settled_state(start * backend.gain)[1][-1], atol=1e-9)
    paths = [str(tmp_path / "a.npz"), str(tmp_path / "b.npz")]
    for path in paths:
        linear_narx().save(path)
    spec = RunSpec(
        backend="model", model_path=paths[0], ensemble_paths=(paths[1],), randomise_gain=0.1, task="global"
    )
    from tdcr.policies.setup import assemble

    first, second = assemble(spec).description, assemble(replace(spec, randomisation_seed=7)).description
    plain = assemble(replace(spec, ensemble_paths=(), randomise_gain=0.0)).description
    assert first["points_mm"] == second["points_mm"] == plain["points_mm"]


def test_lone_strings_and_empty_prior_files_are_refused_clearly(tmp_path):
    with pytest.raises(ValueError, match=r'must be a JSON list, e.g. \["demos.parquet"\]'):
        WarmStartConfig.from_dict({"prior_data": "demos.parquet"})
    with pytest.raises(ValueError, match=r'arm init must be a JSON list, e\.g\. \["a\.pt"\]'):
        Arm.from_value({"init": "a.pt"})
    with pytest.raises(ValueError, match="unknown RunSpec field"):
        Arm.from_value({"spec": {"motion_penalti": 1.0}})
    empty = TransitionRecorder().demonstrations()
    empty.observation = np.zeros((0, OBSERVATION_SIZE))
    empty.next_observation = np.zeros((0, OBSERVATION_SIZE))
    empty.action = np.zeros((0, 2))
    empty.to_parquet(tmp_path / "empty.parquet", {})
    env = local_env()
    with pytest.raises(ValueError, match="no transitions"):
        MixedReplayBuffer(
            10, env.observation_space, env.action_space, "cpu", prior_paths=(str(tmp_path / "empty.parquet"),)
        )
