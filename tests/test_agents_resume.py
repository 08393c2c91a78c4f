"""Resuming SAC from a checkpoint: bit-exact against the uninterrupted run (issue 8)."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import torch

from tdcr.agents.config import SacConfig
from tdcr.agents.sac import TrainResult, train_sac
from tdcr.agents.setup import RunSpec, assemble
from tdcr.sysid.synthetic import linear_narx

TOTAL, CHECKPOINT = 350, 250
"""The checkpoint falls 50 steps into the second 200-step episode, before learning starts."""
CONFIG = SacConfig(seed=4, learning_starts=260)
SCHEDULE = [0, 200, TOTAL]


def train(spec: RunSpec, folder, resume: bool = False) -> TrainResult:
    """A run on a freshly assembled env, as a new process would build it."""
    assembled = assemble(spec)
    return train_sac(
        assembled.env,
        CONFIG,
        TOTAL,
        folder,
        assembled.evaluator,
        SCHEDULE,
        checkpoint_every=CHECKPOINT,
        resume=resume,
    )


def assert_same_state(first, second) -> None:
    """Equal nested dicts/lists of tensors and numbers, bit for bit."""
    if isinstance(first, dict):
        assert first.keys() == second.keys()
        for key in first:
            assert_same_state(first[key], second[key])
    elif isinstance(first, list | tuple):
        assert len(first) == len(second)
        for a, b in zip(first, second, strict=True):
            assert_same_state(a, b)
    elif isinstance(first, torch.Tensor):
        assert torch.equal(first, second)
    else:
        assert first == second


@pytest.fixture(params=["model", "twin"])
def spec(request, tmp_path) -> RunSpec:
    if request.param == "twin":
        return RunSpec(backend="plant")
    path = tmp_path / "linear.npz"
    linear_narx().save(path)
    return RunSpec(backend="model", model_path=str(path))


def test_resumed_run_matches_the_uninterrupted_one_bit_for_bit(tmp_path, spec):
    whole = train(spec, tmp_path / "whole")
    assert (tmp_path / "whole" / "checkpoint" / "environment.pkl").exists()
    shutil.copytree(tmp_path / "whole" / "checkpoint", tmp_path / "resumed" / "checkpoint")
    resumed = train(spec, tmp_path / "resumed", resume=True)

    assert resumed.model.num_timesteps == whole.model.num_timesteps == TOTAL
    # Networks, optimiser moments, entropy coefficient: identical after 100 resumed steps,
    # 90 of them with gradient updates.
    assert resumed.model._n_updates == whole.model._n_updates == TOTAL - CONFIG.learning_starts
    assert_same_state(resumed.model.get_parameters(), whole.model.get_parameters())
    buffers = resumed.model.replay_buffer, whole.model.replay_buffer
    assert buffers[0].pos == buffers[1].pos == TOTAL
    for name in ("observations", "actions", "rewards", "next_observations"):
        np.testing.assert_array_equal(getattr(buffers[0], name)[:TOTAL], getattr(buffers[1], name)[:TOTAL])
    assert [e["step"] for e in resumed.state.evaluations] == SCHEDULE
    assert resumed.state.evaluations == whole.state.evaluations
