"""The reach env takes its widths from the backend (tdcr.envs): four motors through both
checkers, a two-section model's frames, goals of the tip only, and the thesis's
multi-section reward (a penalty on the joint sensor's motion, §6.1)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env as gymnasium_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from tdcr.apg.config import ApgConfig, make_actor
from tdcr.apg.rollout import Bank, ModelRollout
from tdcr.control import WidthError
from tdcr.envs import LocalTask, NarxBackend, PlantBackend, ReachEnv
from tdcr.envs.batched import BatchReachEnv
from tdcr.envs.registration import reward_weights
from tdcr.errors import TdcrError
from tdcr.plant import MujocoTwin, endoscope_channels
from tdcr.plant.config import SectionConfig, TwinConfig
from tdcr.policies.policy_file import mean_action
from tdcr.policies.setup import RunSpec, assemble
from tdcr.sysid.narx import NarxModel, model_workspace
from tdcr.sysid.synthetic import linear_narx

FOUR_MOTORS = np.array([[1.0, 0.0, 0.5, 0.0], [0.0, 1.0, 0.0, 0.5], [0.2, 0.2, 0.2, 0.2]])
"""Four motors, three outputs (normalised gain): redundant, as a two-section robot's tip is."""
TWO_SECTION = np.array([[1.0, 0.5], [0.0, 1.0], [0.0, 0.0], [1.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
"""Tip x = A + B/2, tip y = B, joint x = A (normalised): motor B moves the tip, not the joint."""
SPAN_MM = 140.0
"""Every output of a linear_narx with a gain spans ±70 mm: one normalised unit is 140 mm."""
LAMBDA = 0.5


def two_section_narx() -> NarxModel:
    """A linear two-section model: tip x, y, z and a joint sensor's x, y, z (goal: the tip)."""
    base = linear_narx(gain=TWO_SECTION)
    channels = endoscope_channels(("tip", "joint")).to_dict()
    return NarxModel(base.structure, base.normaliser, base.weights, {"channels": channels})


def test_a_four_motor_env_passes_both_checkers():
    env = ReachEnv(NarxBackend(linear_narx(gain=FOUR_MOTORS)), LocalTask(np.array([10.0, -5.0, 3.0])))
    assert env.action_space.shape == (4,) and env.observation_space.shape == (10 * (3 + 4 + 3 + 1),)
    gymnasium_check_env(env)
    sb3_check_env(
        ReachEnv(NarxBackend(linear_narx(gain=FOUR_MOTORS)), LocalTask(np.array([10.0, -5.0, 3.0])))
    )


def test_the_four_motor_two_section_twin_env_passes_both_checkers():
    """The twin of two sections (0.1 m each, distal tendons at 45°; no joint sensor): motors
    A1, B1, A2, B2, tip x, y, z through the plant backend and the safety layer."""
    config = TwinConfig(
        backbone_length_m=0.2,
        n_segments=20,
        sections=(SectionConfig(0.1, 10, 0.0), SectionConfig(0.1, 10, 45.0)),
    )
    env = ReachEnv(PlantBackend(MujocoTwin(config)), LocalTask(np.array([10.0, 0.0, -190.0])))
    assert env.channels.command_names == ("A1", "B1", "A2", "B2") and env.action_space.shape == (4,)
    gymnasium_check_env(env, skip_render_check=True)
    sb3_check_env(ReachEnv(PlantBackend(MujocoTwin(config)), LocalTask(np.array([10.0, 0.0, -190.0]))))


def test_a_two_section_frame_is_positions_action_tip_direction_distance():
    """6 positions, 2 actions, the unit vector and distance to the goal in the tip's 3 coordinates."""
    env = ReachEnv(NarxBackend(two_section_narx()), LocalTask(np.array([14.0, 0.0, 0.0])), history=2)
    observation, _ = env.reset(seed=0)
    assert observation.shape == (2 * 12,) and env.layout.goal_width == 3
    frame = observation[:12]
    np.testing.assert_allclose(frame[:6], 0.5)  # neutral: mid-range everywhere
    np.testing.assert_array_equal(frame[6:8], 0.0)
    np.testing.assert_allclose(frame[8:11], [1.0, 0.0, 0.0], atol=1e-7)  # the goal lies along +x
    assert frame[11] == pytest.approx(14.0 / SPAN_MM)


def test_the_joint_penalty_costs_its_weight_times_the_joints_normalised_displacement():
    """From (2, −1) mm: holding, then moving B only (the tip moves, the joint does not: no
    penalty), then moving A (joint x from 17.5 to 1.75 mm: 15.75/140 normalised, ×λ)."""
    task = LocalTask(np.array([10.0, 5.0, 0.0]), start_command=np.array([2.0, -1.0]))
    plain = ReachEnv(NarxBackend(two_section_narx()), task)
    penalised = ReachEnv(NarxBackend(two_section_narx()), task, joint_motion_penalty=LAMBDA)
    plain.reset(seed=0)
    _, info = penalised.reset(seed=0)
    workspace = penalised.backend.workspace
    previous = info["position_mm"]
    displacements = []
    for action in ([0.25, -0.125], [0.25, 0.5], [-0.5, 0.5], [0.25, 0.5]):
        _, reward, _, _, info = plain.step(np.array(action))
        _, shaped, _, _, info = penalised.step(np.array(action))
        joint = np.linalg.norm(
            workspace.normalise(info["position_mm"])[3:] - workspace.normalise(previous)[3:]
        )
        assert shaped == reward - LAMBDA * joint  # exactly
        displacements.append(joint)
        previous = info["position_mm"]
    assert displacements[:2] == [0.0, 0.0]
    assert displacements[2] == pytest.approx(15.75 / SPAN_MM, abs=1e-12)
    assert displacements[3] > 0


def test_without_the_penalty_the_reward_is_the_tips_distance_alone():
    """λ = 0: −‖x − x_d‖ over the tip's coordinates, whatever the joint does (bit for bit)."""
    env = ReachEnv(NarxBackend(two_section_narx()), LocalTask(np.array([10.0, 5.0, 0.0])))
    env.reset(seed=0)
    _, reward, _, _, info = env.step(np.array([-0.5, 0.5]))
    workspace = env.backend.workspace
    tip = workspace.normalise(info["position_mm"])[:3] - (
        np.array([10.0, 5.0, 0.0]) - workspace.low_mm[:3]
    ) / (workspace.high_mm[:3] - workspace.low_mm[:3])
    assert reward == -np.linalg.norm(tip)


def test_the_batched_env_and_apg_penalise_the_joint_as_the_env_does():
    model = two_section_narx()
    task = LocalTask(np.array([10.0, 5.0, 0.0]), start_command=np.array([2.0, -1.0]))
    batched = BatchReachEnv([model], task, 2, joint_motion_penalty=LAMBDA)
    singles = [ReachEnv(NarxBackend(model), task, joint_motion_penalty=LAMBDA) for _ in range(2)]
    batched.reset()
    for env in singles:
        env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(20):
        actions = rng.uniform(-1, 1, (2, 2))
        observations, rewards, _, _ = batched.step(actions)
        for i, env in enumerate(singles):
            observation, reward, *_ = env.step(actions[i])
            np.testing.assert_allclose(observations[i], observation, atol=1e-6)
            assert rewards[i] == pytest.approx(reward, abs=1e-6)
    config = ApgConfig(
        batch=1, horizon=20, goal_bank=0, smoothing=1e-9, motion_penalty=0.0, action_penalty=0.0
    )
    bank = Bank(np.array([[2.0, -1.0]]), np.array([[10.0, 5.0, 0.0]]))
    rollout = ModelRollout([model], model_workspace(model), np.ones(3), config, joint_motion_penalty=LAMBDA)
    episodes = {
        "start": [0],
        "goal": [0],
        "member": np.zeros(1, int),
        "delay": np.zeros(1, int),
        "gain": np.ones(1),
    }
    actor = make_actor(config, rollout.layout)
    with torch.no_grad():
        ours = rollout.run(actor, bank, {k: np.asarray(v) for k, v in episodes.items()}).numpy()[0]
    env = ReachEnv(NarxBackend(model), task, joint_motion_penalty=LAMBDA)
    observation, _ = env.reset(seed=0)
    for t in range(20):
        with torch.no_grad():
            action = mean_action(actor, torch.as_tensor(observation)[None])[0].numpy()
        observation, reward, *_ = env.step(action)
        assert ours[t] == pytest.approx(reward, abs=1e-5)  # the motion norms are ε-smoothed (1e-6)


def test_the_joint_penalty_needs_a_second_sensor(tmp_path):
    with pytest.raises(
        WidthError, match=r"joint_motion_penalty needs a second sensor: every output \(x, y, z\)"
    ):
        ReachEnv(
            NarxBackend(linear_narx()), LocalTask(np.array([0.0, 0.0, -180.0])), joint_motion_penalty=0.1
        )
    with pytest.raises(TdcrError, match=r"RunSpec\.joint_motion_penalty needs a second sensor"):
        RunSpec(backend="plant", joint_motion_penalty=0.1)
    linear_narx().save(tmp_path / "endoscope.npz")
    spec = RunSpec(backend="model", model_path=str(tmp_path / "endoscope.npz"), joint_motion_penalty=0.1)
    with pytest.raises(TdcrError, match=r"RunSpec\.joint_motion_penalty needs a second sensor"):
        assemble(spec)


def test_a_run_spec_penalises_the_joint_and_aims_at_the_tip(tmp_path):
    two_section_narx().save(tmp_path / "two.npz")
    spec = RunSpec(
        backend="model",
        model_path=str(tmp_path / "two.npz"),
        task="global",
        grid=2,
        joint_motion_penalty=LAMBDA,
    )
    assembled = assemble(spec)
    assert assembled.env.unwrapped.joint_motion_penalty == LAMBDA
    assert np.shape(assembled.description["points_mm"]) == (4, 3)  # the tip's goals of the 2 × 2 grid
    assert np.shape(assembled.description["neutral_mm"]) == (3,)
    assert RunSpec(**{**spec.to_dict(), "joint_motion_penalty": 0.0}).joint_motion_penalty == 0.0


def test_goals_and_rewarded_axes_are_the_tips_by_its_names():
    env_of = lambda goal: ReachEnv(NarxBackend(two_section_narx()), LocalTask(goal))  # noqa: E731
    with pytest.raises(
        WidthError, match=r"the task's goal has shape \(6,\); a goal is the tip's 3 coordinates \(x, y, z\)"
    ):
        env_of(np.zeros(6))
    np.testing.assert_array_equal(reward_weights("xz", two_section_narx().channels), [1.0, 0.0, 1.0])
    generic = linear_narx(gain=FOUR_MOTORS).channels
    np.testing.assert_array_equal(reward_weights("y1,y3", generic), [1.0, 0.0, 1.0])
    with pytest.raises(
        TdcrError, match=r"reward_axes must be names of \['y1', 'y2', 'y3'\], comma-separated"
    ):
        reward_weights("xyz", generic)
    with pytest.raises(TdcrError, match="reward_axes must be letters of 'xyz'"):
        reward_weights("x_joint", two_section_narx().channels)
