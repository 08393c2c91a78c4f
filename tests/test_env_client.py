"""A client by env id: ``import tdcr`` registers ``tdcr/Reach-v0``, which builds from plain data
(RL Zoo, a plain SB3 script), passes the checkers and truncates where the task ends."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gymnasium_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import tdcr
from tdcr.envs import LocalTask, NarxBackend, TrackTask
from tdcr.envs.registration import settled_position
from tdcr.errors import TdcrError
from tdcr.plant import MujocoTwin
from tdcr.sysid.synthetic import linear_narx


@pytest.fixture(scope="module")
def model_path(tmp_path_factory) -> str:
    path = tmp_path_factory.mktemp("model") / "linear.npz"
    linear_narx().save(path)
    return str(path)


def test_import_tdcr_alone_registers_the_env_id():
    code = (
        "import json, sys, gymnasium, tdcr; "
        "print(json.dumps([tdcr.ENV_ID in gymnasium.registry, 'tdcr.envs' in sys.modules]))"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert json.loads(result.stdout) == [True, False]  # registered without loading the env code


def test_the_id_builds_with_defaults_the_twin_at_the_documented_local_goal():
    env = gym.make(tdcr.ENV_ID)
    _, info = env.reset(seed=0)
    reach = env.unwrapped
    assert isinstance(reach.backend.plant.plant, MujocoTwin)  # behind the safety layer
    expected = settled_position(reach.backend, (4.0, 4.0))
    np.testing.assert_allclose(info["goal_mm"], expected, atol=0.5)  # the twin's readings are noisy
    assert np.linalg.norm(expected[:2]) > 30  # (4, 4) mm bends the tip well away from neutral
    sb3_check_env(gym.make(tdcr.ENV_ID))


def test_model_backend_by_id_passes_both_checkers(model_path):
    for task in ("local", "global"):
        gymnasium_check_env(gym.make(tdcr.ENV_ID, backend="model", model=model_path, task=task).unwrapped)
        sb3_check_env(gym.make(tdcr.ENV_ID, backend="model", model=model_path, task=task))


def test_plain_data_kwargs_reach_the_env(tmp_path, model_path):
    env = gym.make(
        tdcr.ENV_ID, backend="model", model=model_path, goal=[10.0, -5.0, -180.0], reward_axes="xz"
    )
    _, info = env.reset(seed=0)
    np.testing.assert_array_equal(info["goal_mm"], [10.0, -5.0, -180.0])
    np.testing.assert_array_equal(env.unwrapped.task.reward_weights, [1.0, 0.0, 1.0])
    config = tmp_path / "twin.json"
    config.write_text(json.dumps({"seed": 4, "tendon_friction_n": 0.1}))
    for twin_config in ({"seed": 4, "tendon_friction_n": 0.1}, str(config)):
        twin = gym.make(tdcr.ENV_ID, twin_config=twin_config, goal=[0, 0, -195]).unwrapped.backend.plant.plant
        assert (twin.config.seed, twin.config.tendon_friction_n) == (4, 0.1)
    with pytest.raises(TdcrError, match="backend must be"):
        gym.make(tdcr.ENV_ID, backend="bench")
    with pytest.raises(TdcrError, match="model=PATH"):
        gym.make(tdcr.ENV_ID, backend="model")
    with pytest.raises(TypeError, match="unexpected keyword"):
        gym.make(tdcr.ENV_ID, backend="model", model=model_path, gaol=[0, 0, 0])


def test_truncation_follows_the_tasks_episode_steps(model_path):
    reference = np.tile([20.0, 0.0, -180.0], (7, 1))
    env = gym.make(tdcr.ENV_ID, backend=NarxBackend(linear_narx()), task=TrackTask(reference))
    env.reset(seed=0)
    ends = [env.step(np.zeros(2))[3] for _ in range(7)]
    assert ends == [False] * 6 + [True]
    track = gym.make(tdcr.ENV_ID, backend="model", model=model_path, task="track")
    assert track.unwrapped.task.episode_steps == 12 * 200  # the 12-goal skew-sine reference
    local = gym.make(tdcr.ENV_ID, backend=NarxBackend(linear_narx()), task=LocalTask(np.zeros(3)))
    local.reset(seed=0)
    assert [local.step(np.zeros(2))[3] for _ in range(200)].index(True) == 199


def test_a_plain_sb3_script_trains_on_the_id(tmp_path, model_path):
    """SAC by id in a fresh interpreter, as a plain script would: 210 steps with
    ``learning_starts`` 200 give one episode (the env truncates at 200) and 210 − 200 = 10
    gradient steps. The nets (16, 16), batch 16 and a 1000-step buffer keep it to seconds
    (measured on 2 cores: 4 s, 30 s at load 11, mostly imports; the former 300 steps on SAC's
    default nets took 16 s and 330 s), so the 600 s timeout only catches a hang."""
    kwargs = json.dumps({"backend": "model", "model": model_path, "task": "global"})
    script = textwrap.dedent(
        f"""
        import json
        import gymnasium
        from stable_baselines3 import SAC
        import tdcr  # registers the env, nothing else is used

        env = gymnasium.make("tdcr/Reach-v0", **json.loads({kwargs!r}))
        model = SAC(
            "MlpPolicy",
            env,
            buffer_size=1000,
            learning_starts=200,
            batch_size=16,
            policy_kwargs={{"net_arch": [16, 16]}},
            seed=0,
            device="cpu",
        )
        model.learn(210)
        summary = {{"steps": model.num_timesteps, "episodes": len(model.ep_info_buffer)}}
        print(json.dumps({{**summary, "updates": model._n_updates}}))
        """
    )
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-2000:]
    assert json.loads(result.stdout.strip().splitlines()[-1]) == {"steps": 210, "episodes": 1, "updates": 10}
