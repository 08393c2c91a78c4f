"""System identification for any system: widths from the data, a plain-array entry point.

The endoscope has 2 inputs and 3 outputs; a single-input single-output plant and a
3-input, 2-output system go through the same fit, simulators and model file.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from tdcr.sysid.narx import BatchNarxSimulator, NarxModel, NarxSimulator
from tdcr.sysid.network import NarxStructure, NarxWeights, Normaliser
from tdcr.sysid.train import TrainConfig, TrainingError, identify_arrays

SIGMA = 0.005
"""Equation noise of the teacher systems (output units)."""
DELAYS = (1, 2)


def teacher_run(n_inputs: int, n_outputs: int, length: int, seed: int, noise: float):
    """A known NARX system with equation noise: y[t] = f(u[t-1], u[t-2], y[t-1], y[t-2]) + ε.

    Returns commands (T, n_u), noisy outputs and noise-free outputs (T, n_y). The feedback
    weights are shrunk so the system is stable; commands are square waves held 10 samples.
    """
    rng = np.random.default_rng(seed)
    structure = NarxStructure(DELAYS, DELAYS, hidden=5, n_inputs=n_inputs, n_outputs=n_outputs)
    teacher = NarxWeights.initial(structure, np.random.default_rng(100 + n_inputs))
    teacher.w1[:, 2 * n_inputs :] *= 0.3
    u = np.repeat(rng.uniform(0, 1, (length // 10, n_inputs)), 10, axis=0)
    y, clean = np.full((length, n_outputs), 0.5), np.full((length, n_outputs), 0.5)
    for t in range(2, length):
        y[t] = teacher.forward(np.concatenate([u[t - 1], u[t - 2], y[t - 1], y[t - 2]]))
        y[t] += rng.normal(0, noise, n_outputs)
        clean[t] = teacher.forward(np.concatenate([u[t - 1], u[t - 2], clean[t - 1], clean[t - 2]]))
    return u, y, clean


@pytest.mark.parametrize(("n_inputs", "n_outputs"), [(1, 1), (3, 2)])
def test_identify_arrays_recovers_systems_of_other_widths(n_inputs, n_outputs):
    u, y, _ = teacher_run(n_inputs, n_outputs, length=4000, seed=0, noise=SIGMA)
    config = TrainConfig(structure=NarxStructure(DELAYS, DELAYS, hidden=10), br_epochs=150, lm_epochs=10)
    model = identify_arrays(u, y, config, sample_time_s=0.01)
    assert (model.structure.n_inputs, model.structure.n_outputs) == (n_inputs, n_outputs)
    assert model.metadata["sample_time_s"] == 0.01
    assert model.metadata["train_config"]["structure"]["n_inputs"] == n_inputs
    # A second, independent run of the same system, noise-free: the model's free run tracks
    # it closer than one sample of the equation noise (the fit removed the noise, not the
    # dynamics).
    u_val, _, clean_val = teacher_run(n_inputs, n_outputs, length=1500, seed=1, noise=0.0)
    predicted = model.free_run_mm(u_val, clean_val)
    rms = np.sqrt(np.mean((predicted - clean_val)[2:] ** 2))
    assert rms < SIGMA


def test_simulators_and_model_file_take_the_widths_of_the_model(tmp_path):
    u, y, _ = teacher_run(3, 2, length=1200, seed=2, noise=SIGMA)
    config = TrainConfig(structure=NarxStructure(DELAYS, DELAYS, hidden=6), br_epochs=20, closed_loop=False)
    model = identify_arrays(u, y, config)
    model.save(tmp_path / "model.npz")
    loaded = NarxModel.load(tmp_path / "model.npz")
    assert (loaded.structure.n_inputs, loaded.structure.n_outputs) == (3, 2)
    np.testing.assert_array_equal(loaded.weights.w1, model.weights.w1)
    reference = model.free_run_mm(u[:50], y[:50])
    single = NarxSimulator(loaded)
    single.reset(u[:1], y[:2])
    stepped = np.array([single.step(command) for command in u[1:49]])
    np.testing.assert_allclose(stepped, reference[2:], atol=1e-12)
    batch = BatchNarxSimulator(loaded, 2)
    batch.reset(np.stack([u[:1]] * 2), np.stack([y[:2]] * 2))
    for t, command in enumerate(u[1:49]):
        np.testing.assert_allclose(batch.step(np.stack([command] * 2)), [reference[t + 2]] * 2, atol=1e-12)


def test_model_files_without_widths_are_the_endoscopes(tmp_path):
    """Files written before the widths were stored load as 2 inputs and 3 outputs."""
    u, y, _ = teacher_run(2, 3, length=600, seed=3, noise=SIGMA)
    model = identify_arrays(u, y, TrainConfig(structure=NarxStructure(DELAYS, DELAYS, 4), br_epochs=2))
    model.save(tmp_path / "model.npz")
    with np.load(tmp_path / "model.npz") as archive:
        arrays = {name: archive[name] for name in archive.files}
    meta = json.loads(str(arrays["meta"]))
    del meta["structure"]["n_inputs"], meta["structure"]["n_outputs"]
    arrays["meta"] = np.array(json.dumps(meta))
    np.savez(tmp_path / "old.npz", **arrays)
    old = NarxModel.load(tmp_path / "old.npz")
    assert (old.structure.n_inputs, old.structure.n_outputs) == (2, 3)


def test_plain_arrays_are_checked_before_fitting():
    good = np.zeros((400, 2))
    with pytest.raises(TrainingError, match="same T"):
        identify_arrays(good, np.zeros((300, 3)), TrainConfig())
    bad = good.copy()
    bad[10, 0] = np.nan
    with pytest.raises(TrainingError, match="finite"):
        identify_arrays(bad, np.zeros((400, 3)), TrainConfig())
    with pytest.raises(TrainingError, match="sample_time_s"):
        identify_arrays(good, np.zeros((400, 3)), TrainConfig(), sample_time_s=-1.0)
    with pytest.raises(ValueError, match="n_inputs must be an integer >= 1"):
        NarxStructure(n_inputs=0)


@pytest.mark.parametrize(("n_inputs", "n_outputs"), [(2, 3), (3, 2)])
def test_every_narx_forward_pass_agrees_with_the_regressor_reference(n_inputs, n_outputs):
    """The NARX forward pass has four implementations, each kept for its speed: the regressor
    form :meth:`NarxWeights.forward` (training's reference), training's free run, the NumPy
    delay-line simulators, and the differentiable Torch free run. All four give one free run."""
    import torch

    from tdcr.experts.trajectories import TorchNarx
    from tdcr.sysid.jacobians import free_run

    rng = np.random.default_rng(5)
    structure = NarxStructure((1, 3), (1, 2), hidden=6, n_inputs=n_inputs, n_outputs=n_outputs)
    weights = NarxWeights.initial(structure, rng)
    weights.w1[:, structure.n_inputs * 2 :] *= 0.3
    u, y = rng.uniform(0, 1, (60, n_inputs)), rng.uniform(0, 1, (60, n_outputs))
    normaliser = Normaliser(np.zeros(n_inputs), np.ones(n_inputs), np.zeros(n_outputs), np.ones(n_outputs))
    model = NarxModel(structure, normaliser, weights)
    depth = structure.max_delay
    # The reference: regressors built from the model's own past predictions, one at a time.
    reference = y.copy()
    for t in range(depth, len(u)):
        z = np.concatenate(
            [u[t - d] for d in structure.input_delays] + [reference[t - d] for d in structure.feedback_delays]
        )
        reference[t] = weights.forward(z)
    np.testing.assert_allclose(free_run(weights, structure, u, y), reference[depth:], atol=1e-12)
    np.testing.assert_allclose(model.free_run_mm(u, y), reference, atol=1e-12)
    narx = TorchNarx(model)
    lines = narx.initial_lines([(u[: depth - 1], y[:depth])])
    torch_run = narx.run(lines, torch.as_tensor(u[depth - 1 : -1])[None]).numpy()[0]
    np.testing.assert_allclose(torch_run, reference[depth:], atol=1e-12)
