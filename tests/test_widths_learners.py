"""The learners take their widths from the model and their files record them
(tdcr.apg, tdcr.imitation, tdcr.policies.policy_file): APG and cloning on four motors, the
batched env with four actions, and a policy of other widths refused in one line."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tdcr.apg.config import ApgConfig
from tdcr.apg.learner import train_apg
from tdcr.control import FrameLayout, WidthError
from tdcr.envs import LocalTask, NarxBackend, ReachEnv
from tdcr.envs.evaluation import goal_evaluator
from tdcr.envs.registration import grid_points
from tdcr.experts.trajectories import ExpertConfig, generate_experts
from tdcr.imitation.clone import CloneConfig, clone, save_student
from tdcr.imitation.expert_replay import replay_experts
from tdcr.plant import Channel, Channels
from tdcr.policies.policy_file import PolicyFile, PolicyFileError, check_controller, save_policy
from tdcr.sac.config import SacConfig
from tdcr.sysid.narx import NarxModel
from tdcr.sysid.synthetic import linear_narx

FOUR_MOTORS = np.array([[1.0, 0.0, 0.5, 0.0], [0.0, 1.0, 0.0, 0.5], [0.2, 0.2, 0.2, 0.2]])
"""Four motors, three outputs (normalised gain)."""
FOUR_LAYOUT = FrameLayout(3, 4, 3)
"""Its frames: 3 positions, 4 actions, 3 direction, 1 distance = 11 values; 110 observed."""


def four_motor_env(goal: np.ndarray) -> ReachEnv:
    return ReachEnv(NarxBackend(linear_narx(gain=FOUR_MOTORS)), LocalTask(goal))


def test_apg_learns_on_four_motors_and_records_their_widths(tmp_path):
    """The 2⁴ grid's settled points; the goal of point 5 is reachable. 20 iterations take the
    error from about 77 mm (the untrained policy) to about 7 mm (measured); asserted: halved."""
    model = linear_narx(gain=FOUR_MOTORS)
    commands, positions = grid_points(NarxBackend(model), 2, 0.5)
    assert commands.shape == (16, 4) and positions.shape == (16, 3)
    config = ApgConfig(
        iterations=20,
        batch=16,
        horizon=30,
        goal_bank=0,
        evaluations=2,
        motion_penalty=0.0,
        action_penalty=0.0,
    )
    evaluator = goal_evaluator(NarxBackend(model), positions[5], steps=30)
    result = train_apg([model], commands, positions, np.ones(3), config, tmp_path, evaluator, progress=False)
    assert np.isfinite(result.final_loss)
    assert result.evaluations[-1]["score_mm"] < 0.5 * result.evaluations[0]["score_mm"]
    policy = PolicyFile(result.policy_path)
    assert (policy.observation_size, policy.action_size) == (10 * FOUR_LAYOUT.size, 4)
    assert FrameLayout.of(policy.channels) == FOUR_LAYOUT
    observation, _ = four_motor_env(positions[5]).reset(seed=0)
    assert policy(observation).shape == (4,)


def test_cloning_on_four_motors_fits_the_replayed_experts(tmp_path):
    """Five pairs of the 2⁴ grid: replayed in the env the experts' paths are the optimiser's own
    (to rounding), and cloning lowers the training MSE (0.34 → 0.02 measured; asserted: a fifth)."""
    model = linear_narx(gain=FOUR_MOTORS)
    pairs = [(0, 15), (15, 0), (3, 12), (5, 10), (6, 9)]
    experts = generate_experts(model, ExpertConfig(grid=2, horizon=10, per_pair=2, max_iterations=10), pairs)
    assert experts.inputs_mm.shape == (10, 10, 4) and experts.points_commands_mm.shape == (16, 4)
    demos = replay_experts(model, experts)
    assert demos.observation.shape == (100, 110) and demos.action.shape == (100, 4)
    np.testing.assert_allclose(demos.positions_mm.reshape(10, 10, 3), experts.positions_mm, atol=1e-9)
    env = four_motor_env(experts.points_mm[0])
    result = clone(demos, env, SacConfig(seed=0), CloneConfig(max_epochs=40, batch_size=16))
    assert all(np.isfinite(result.train_mse)) and min(result.train_mse) < 0.2 * result.train_mse[0]
    student = PolicyFile(save_student(result, tmp_path / "student.pt", {}))
    assert student.action_size == 4 and FrameLayout.of(student.channels) == FOUR_LAYOUT
    check_controller(student, env, "student.pt")  # fits the env it was cloned for


def flat_tip_env() -> ReachEnv:
    """2 motors and 4 outputs (tip x, y; joint x, y), goal the tip's 2: frames of 9 values,
    the endoscope's size but not its widths."""
    base = linear_narx(gain=np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0], [0.0, 0.0]]))
    channels = Channels(
        commands=(Channel("A", "mm"), Channel("B", "mm")),
        tendons=("A", "B", "C", "D"),
        outputs=tuple(
            Channel(n, "mm", s) for n, s in (("x", "tip"), ("y", "tip"), ("xj", "joint"), ("yj", "joint"))
        ),
    )
    model = NarxModel(base.structure, base.normaliser, base.weights, {"channels": channels.to_dict()})
    return ReachEnv(NarxBackend(model), LocalTask(np.array([10.0, 0.0])))


def constant_actor(observation_size: int, actions: int) -> torch.nn.Module:
    actor = torch.nn.Module()
    actor.latent_pi = torch.nn.Sequential(torch.nn.Linear(observation_size, 8), torch.nn.ReLU())
    actor.mu = torch.nn.Linear(8, actions)
    return actor


def test_a_policy_of_other_widths_is_refused_in_one_line_even_of_the_same_sizes(tmp_path):
    endoscope = ReachEnv(NarxBackend(linear_narx()), LocalTask(np.array([0.0, 0.0, -180.0])))
    other = flat_tip_env()
    assert other.observation_space.shape == endoscope.observation_space.shape == (90,)
    assert other.action_space.shape == endoscope.action_space.shape == (2,)
    path = save_policy(tmp_path / "flat.pt", constant_actor(90, 2), 90, 2, [8], channels=other.channels)
    check_controller(PolicyFile(path), other, "flat.pt")
    message = (
        r"^policy flat\.pt was made for 2 commands \(A, B\), 4 outputs \(x, y, xj, yj\), goal x, y; this one"
    )
    with pytest.raises(WidthError, match=message):
        check_controller(PolicyFile(path), endoscope, "flat.pt")
    four = save_policy(
        tmp_path / "four.pt",
        constant_actor(110, 4),
        110,
        4,
        [8],
        channels=four_motor_env(np.zeros(3)).channels,
    )
    with pytest.raises(
        PolicyFileError, match="policy expects observations of size 110, the environment gives 90"
    ):
        check_controller(PolicyFile(four), endoscope, "four.pt")


def test_a_policy_file_without_widths_is_the_endoscopes_if_its_sizes_say_so(tmp_path):
    """Files written before the widths were recorded: 2 actions and frames of 9 values are the
    endoscope's (every such file was); they fit the endoscope only. Other sizes fit nothing."""
    legacy = PolicyFile(save_policy(tmp_path / "old.pt", constant_actor(90, 2), 90, 2, [8]))
    assert legacy.channels.output_names == ("x", "y", "z")
    check_controller(legacy, ReachEnv(NarxBackend(linear_narx()), LocalTask(np.zeros(3))), "old.pt")
    with pytest.raises(WidthError, match=r"policy old\.pt was made for 2 commands"):
        check_controller(legacy, flat_tip_env(), "old.pt")
    unknown = PolicyFile(save_policy(tmp_path / "old4.pt", constant_actor(110, 4), 110, 4, [8]))
    assert unknown.channels is None
    with pytest.raises(PolicyFileError, match="written before policies recorded their widths"):
        check_controller(unknown, four_motor_env(np.zeros(3)), "old4.pt")
