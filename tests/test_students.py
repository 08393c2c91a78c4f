"""Students for many seeds: one replay of the experts, one student per seed, the first evaluated."""

from __future__ import annotations

import json

import pytest
import torch

from tdcr.experts.trajectories import ExpertConfig, generate_experts
from tdcr.imitation.students import clone_one_student, clone_students
from tdcr.policies.demonstrations import Demonstrations
from tdcr.policies.policy_file import PolicyFile
from tdcr.sysid.synthetic import linear_narx

HORIZON = 20


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("inputs")
    model = linear_narx()
    model.save(folder / "model.npz")
    config = ExpertConfig(grid=2, extent=0.5, horizon=HORIZON, per_pair=1, max_iterations=20, settle_s=2.0)
    experts = generate_experts(model, config)
    experts.save(folder / "experts.npz")
    return folder / "model.npz", folder / "experts.npz", len(experts)


def test_one_replay_serves_a_student_per_seed(tmp_path, inputs):
    model_path, experts_path, trajectories = inputs
    run = clone_students(model_path, experts_path, tmp_path, [3, 5], 4, None)
    assert run.transitions == trajectories * HORIZON == 16 * HORIZON  # 2 × 2 points: 16 ordered pairs
    assert len(Demonstrations.from_parquet(run.demos_path).step) == run.transitions
    assert sorted(run.students) == [3, 5]
    assert run.students[3] == tmp_path / "student-seed3.pt"
    students = {seed: PolicyFile(path) for seed, path in run.students.items()}
    assert {(s.observation_size, s.action_size) for s in students.values()} == {(90, 2)}
    assert students[3].metadata["seed"] == 3 and students[5].metadata["seed"] == 5
    assert not torch.equal(students[3].mu.weight, students[5].mu.weight)  # each seed its own actor
    assert all(summary["epochs"] == 4 for summary in run.summaries.values())  # patience 20 > 4 epochs
    assert run.curve.exists()
    assert set(run.evaluation) == {"model"}  # no plant config: the model only
    assert (tmp_path / "student_model.png").exists()


def test_tdcr_clone_writes_one_student_and_its_record(tmp_path, inputs):
    model_path, experts_path, trajectories = inputs
    payload = clone_one_student(model_path, experts_path, tmp_path, 0, 2, None)
    assert payload["student"] == str(tmp_path / "student.pt")
    assert payload["transitions"] == trajectories * HORIZON
    assert payload["epochs"] == 2
    assert json.loads((tmp_path / "clone.json").read_text()) == payload
