"""Expert replay: the trajectory optimiser's input sequences run in the model env (thesis §3.4.2).

Each expert input sequence is replayed in the model environment from its start point, so
the observations are exactly the ones the environment defines; the transitions are stored
in the schema of :mod:`tdcr.policies.demonstrations`.
"""

from __future__ import annotations

from tdcr.envs import LocalTask, NarxBackend, ReachEnv
from tdcr.experts.trajectories import ExpertSet, goal_points
from tdcr.plant.config import TRACKER_RATE_HZ
from tdcr.policies.demonstrations import Demonstrations, TransitionRecorder
from tdcr.sysid.narx import NarxModel


def replay_experts(model: NarxModel, experts: ExpertSet) -> Demonstrations:
    """Run every expert input sequence in the model env from its start point."""
    settle_s = experts.metadata.get("settle_steps", 120) / TRACKER_RATE_HZ
    backend = NarxBackend(model, settle_s=settle_s)
    recorder = TransitionRecorder()
    goals = goal_points(experts, model)
    for index in range(len(experts)):
        start = experts.points_commands_mm[experts.start[index]]
        goal = goals[experts.goal[index]]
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
