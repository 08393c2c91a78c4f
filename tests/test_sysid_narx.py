"""The NARX network and its training: synthetic recovery, Jacobians, simulators, model files."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from tdcr.plant import endoscope_channels
from tdcr.sysid import jacobians
from tdcr.sysid.jacobians import (
    ONE_STEP_CHUNK,
    SeriesParallelNormalEquations,
    TrainingError,
    free_run,
    free_run_normal_equations,
    free_run_sse,
    series_parallel_normal_equations,
)
from tdcr.sysid.narx import BatchNarxSimulator, ModelFileError, NarxModel, NarxSimulator
from tdcr.sysid.network import NarxStructure, NarxWeights, Normaliser, regressor_matrix
from tdcr.sysid.recording import Recording
from tdcr.sysid.train import TrainConfig, contiguous_blocks, identify, train_bayesian_lm, train_closed_loop_lm

SMALL = NarxStructure(input_delays=(1, 2), feedback_delays=(1, 2), hidden=10, n_inputs=2, n_outputs=3)
TEACHER = NarxStructure(input_delays=(1, 2), feedback_delays=(1, 2), hidden=5, n_inputs=2, n_outputs=3)
SIGMA = 0.005


def teacher_data(length: int = 3000, seed: int = 0, noise: float = SIGMA):
    """A known NARX system with equation noise σ: y[t] = f(u[t-1..2], y[t-1..2]) + ε."""
    rng = np.random.default_rng(seed)
    teacher = NarxWeights.initial(TEACHER, rng)
    teacher.w1[:, 4:] *= 0.3  # contractive feedback: a stable system
    u = np.repeat(rng.uniform(0, 1, (length // 10, 2)), 10, axis=0)
    y, clean = np.full((length, 3), 0.5), np.full((length, 3), 0.5)
    for t in range(2, length):
        y[t] = teacher.forward(np.concatenate([u[t - 1], u[t - 2], y[t - 1], y[t - 2]])) + rng.normal(
            0, noise, 3
        )
        clean[t] = teacher.forward(np.concatenate([u[t - 1], u[t - 2], clean[t - 1], clean[t - 2]]))
    return u, y, clean


@pytest.fixture(scope="module")
def fitted():
    u, y, clean = teacher_data()
    z = regressor_matrix(SMALL, u, y)
    result = train_bayesian_lm(
        NarxWeights.initial(SMALL, np.random.default_rng(1)),
        z,
        y[2:],
        SMALL,
        TrainConfig(structure=SMALL, br_epochs=150),
    )
    return result, u, y, clean


def test_bayesian_lm_recovers_a_known_narx_system(fitted):
    result, u, _, clean = fitted
    predicted = free_run(result.weights, SMALL, u, clean)
    rms = np.sqrt(np.mean((predicted - clean[2:]) ** 2))
    assert rms < SIGMA  # the free run tracks the noise-free system better than one noise sample
    assert rms < 0.01 * clean.std()


def test_evidence_framework_estimates_noise_and_effective_parameters(fitted):
    result = fitted[0]
    last = result.history[-1]
    # β = (N − γ)/(2 E_D) estimates 1/(2σ²) for equation noise σ; γ counts well-determined
    # parameters: more than zero, at most P (here the student has spare units).
    assert last.beta == pytest.approx(1 / (2 * SIGMA**2), rel=0.1)
    assert 0 < last.gamma < SMALL.n_parameters
    assert last.alpha > 0
    assert all(0 <= r.gamma <= SMALL.n_parameters for r in result.history)
    errors = [r.error for r in result.history]
    assert errors[-1] < 0.01 * errors[0]


@pytest.mark.parametrize(
    "structure", [SMALL, NarxStructure((1, 3), (1, 2, 4), hidden=6, n_inputs=3, n_outputs=2)]
)
def test_one_step_normal_equations_match_the_autodiff_jacobian(structure):
    """JᵀJ and Jᵀe assembled from per-sample sums (never J itself) equal those of the
    one-step Jacobian from ``torch.func.jacfwd``, over more than one chunk of samples."""
    rng = np.random.default_rng(2)
    weights = NarxWeights.initial(structure, rng)
    z = rng.uniform(0, 1, (ONE_STEP_CHUNK + 7, structure.n_regressors))
    target = rng.uniform(0, 1, (len(z), structure.n_outputs))

    jacobian = torch.func.jacfwd(lambda theta: _torch_forward(theta, z, structure))(
        torch.tensor(weights.flat)
    )
    jacobian = jacobian.numpy().reshape(-1, structure.n_parameters)
    errors, jtj, jte = series_parallel_normal_equations(weights, z, target, structure)
    np.testing.assert_allclose(errors, weights.forward(z) - target, atol=1e-12)
    np.testing.assert_allclose(jtj, jacobian.T @ jacobian, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(jte, jacobian.T @ errors.ravel(), rtol=1e-12, atol=1e-10)


def test_one_step_normal_equations_follow_the_masks_that_flip_epoch_after_epoch():
    """Kept across epochs, the ReLU masks' Gram matrix is updated with the units that flipped
    (small steps) or recomputed (a large one); every epoch equals a fresh computation."""
    rng = np.random.default_rng(9)
    weights = NarxWeights.initial(SMALL, rng)
    z = rng.uniform(0, 1, (3000, SMALL.n_regressors))
    target = rng.uniform(0, 1, (len(z), 3))
    kept = SeriesParallelNormalEquations(z, target, SMALL)
    theta, masks = weights.flat, None
    for scale in (0.0, 0.01, 0.01, 1.0, 0.01):
        theta = theta + rng.normal(0, scale, theta.shape)
        weights = NarxWeights.from_flat(theta, SMALL)
        new_masks = z @ weights.w1.T + weights.b1 > 0
        if masks is not None and scale < 0.1:
            assert 0 < np.count_nonzero(new_masks != masks) < masks.size / 4  # an update, not a recomputation
        masks = new_masks
        fresh = series_parallel_normal_equations(weights, z, target, SMALL)
        for value, expected in zip(kept(weights), fresh, strict=True):
            np.testing.assert_allclose(value, expected, rtol=1e-12, atol=1e-9)


def test_a_diverging_free_run_is_refused_not_returned():
    """Feedback gain far above 1: the compiled free run overflows like the NumPy one did (to
    inf, then NaN), and training is told instead of fitting to NaN."""
    rng = np.random.default_rng(10)
    weights = NarxWeights.initial(SMALL, rng)
    weights.w1[:, 4:] = 5.0
    weights.w2[:] = 1.0
    u, y = rng.uniform(0, 1, (600, 2)), rng.uniform(0, 1, (600, 3))
    assert not np.all(np.isfinite(free_run(weights, SMALL, u, y)))
    assert free_run_sse(weights, SMALL, u, y) == float("inf")
    with pytest.raises(TrainingError, match="diverged"):
        free_run_normal_equations(weights, SMALL, u, y)


def _torch_forward(theta, z, structure=SMALL):
    w1, b1, w2, b2 = _torch_weights(theta, structure)
    return torch.relu(torch.as_tensor(z) @ w1.T + b1) @ w2.T + b2


@pytest.mark.parametrize("dead_units", [(), (0, 3)])
@pytest.mark.parametrize(
    "structure",
    [SMALL, NarxStructure(input_delays=(1, 4), feedback_delays=(1, 3, 5), hidden=6, n_inputs=2, n_outputs=3)],
)
def test_free_run_jacobian_matches_forward_mode_autodiff(structure, dead_units):
    """Also with hidden units that never activate (their columns of J are zero and the rest is
    computed on the network without them)."""
    rng = np.random.default_rng(3)
    weights = NarxWeights.initial(structure, rng)
    weights.w1 *= 0.5
    weights.b1[list(dead_units)] = -50.0
    length, depth = 40, structure.max_delay
    u, y = rng.uniform(0, 1, (length, 2)), rng.uniform(0, 1, (length, 3))
    errors, jtj, jte, jacobian = free_run_normal_equations(weights, structure, u, y, keep_jacobian=True)
    ut, yt = torch.tensor(u), torch.tensor(y)

    def run(theta):
        w = _torch_weights(theta, structure)
        predicted = [yt[t] for t in range(depth)]
        for t in range(depth, length):
            z = torch.cat(
                [ut[t - d] for d in structure.input_delays]
                + [predicted[t - d] for d in structure.feedback_delays]
            )
            predicted.append(torch.relu(w[0] @ z + w[1]) @ w[2].T + w[3])
        return torch.stack(predicted[depth:]).reshape(-1)

    expected = torch.func.jacfwd(run)(torch.tensor(weights.flat)).numpy()
    np.testing.assert_allclose(jacobian, expected, atol=1e-12)
    np.testing.assert_allclose(jtj, jacobian.T @ jacobian, atol=1e-9)
    np.testing.assert_allclose(jte, jacobian.T @ errors.ravel(), atol=1e-10)
    np.testing.assert_allclose(errors, free_run(weights, structure, u, y) - y[depth:], atol=1e-12)


def test_free_run_normal_equations_do_not_depend_on_the_chunking(monkeypatch):
    """The sensitivities of the last delays carry over from one chunk of samples to the next:
    chunks of 7 samples give what one chunk gives (which matches autodiff, above)."""
    structure = NarxStructure(
        input_delays=(1, 4), feedback_delays=(1, 3, 5), hidden=6, n_inputs=2, n_outputs=3
    )
    rng = np.random.default_rng(11)
    weights = NarxWeights.initial(structure, rng)
    weights.w1 *= 0.5
    u, y = rng.uniform(0, 1, (60, 2)), rng.uniform(0, 1, (60, 3))
    whole = free_run_normal_equations(weights, structure, u, y, keep_jacobian=True)
    monkeypatch.setattr(jacobians, "CHUNK", 7)
    for keep in (True, False):
        chunked = free_run_normal_equations(weights, structure, u, y, keep_jacobian=keep)
        for value, expected in zip(chunked[:3], whole[:3], strict=True):
            np.testing.assert_allclose(value, expected, rtol=1e-12, atol=1e-12)
        if keep:
            np.testing.assert_allclose(chunked[3], whole[3], rtol=1e-12, atol=1e-14)


def _torch_weights(theta, structure):
    n_in, hidden, n_out = structure.n_regressors, structure.hidden, structure.n_outputs
    return (
        theta[: hidden * n_in].reshape(hidden, n_in),
        theta[hidden * n_in : hidden * (n_in + 1)],
        theta[hidden * (n_in + 1) : hidden * (n_in + 1 + n_out)].reshape(n_out, hidden),
        theta[-n_out:],
    )


def test_closed_loop_stage_reaches_the_noise_free_system_and_keeps_its_best_weights():
    noise = 0.02
    u, y, clean = teacher_data(length=1500, seed=4, noise=noise)
    slices = contiguous_blocks(1500, (0.7, 0.15, 0.15))
    blocks = {name: (u[s], y[s]) for name, s in slices.items()}
    z = regressor_matrix(SMALL, *blocks["train"])
    config = TrainConfig(structure=SMALL, br_epochs=2, lm_epochs=20)  # stage 1 stopped early on purpose
    stage1 = train_bayesian_lm(
        NarxWeights.initial(SMALL, np.random.default_rng(0)), z, blocks["train"][1][2:], SMALL, config
    )
    stage2 = train_closed_loop_lm(stage1.weights, SMALL, blocks, config)

    def error_to_the_clean_system(weights) -> float:  # held-out test block, free run
        u_test, y_test = blocks["test"]
        difference = free_run(weights, SMALL, u_test, y_test) - clean[slices["test"]][2:]
        return float(np.sqrt(np.mean(difference**2)))

    # The noise-free system is the best any model can free-run to; stage 2 gets within σ/5 of
    # it on data it never selected on, from a stage-1 start that was off by more than σ.
    assert error_to_the_clean_system(stage1.weights) > noise
    assert error_to_the_clean_system(stage2.weights) < noise / 5
    after = free_run_sse(stage2.weights, SMALL, *blocks["validation"])
    before = free_run_sse(stage1.weights, SMALL, *blocks["validation"])
    assert after == pytest.approx(min([before] + [r.validation for r in stage2.history]))


def test_identify_recovers_the_synthetic_system_to_the_noise_floor():
    """``identify`` end to end on a recording of a known NARX system with equation noise σ
    (normalised): the free run of the identified model on the held-out test block is within
    10 % of σ against the recorded data on every axis (the true system's own free-run error
    there is σ) and within σ/5 of the noise-free system."""
    u, y, clean = teacher_data()
    low_u, span_u = np.array([-8.0, -8.0]), 16.0
    low_y, span_y = np.array([-70.0, -70.0, -200.0]), np.array([140.0, 140.0, 40.0])
    count = len(u)
    recording = Recording(
        time_s=np.arange(count) * 0.025,
        commands_mm=low_u + span_u * u,
        displacement_mm=np.zeros((count, 4)),
        tension_n=np.full((count, 4), 0.15),
        positions_mm=low_y + span_y * y,
        valid=np.ones(count, dtype=bool),
        repaired=np.zeros(count, dtype=bool),
        clipped=np.zeros(count, dtype=bool),
        metadata={"channels": endoscope_channels().to_dict()},
    )
    model = identify(recording, TrainConfig(structure=SMALL, br_epochs=60, lm_epochs=10, seed=1))
    assert model.channels == endoscope_channels()
    sigma_mm = SIGMA * span_y
    assert np.all(np.array(model.metadata["free_run_rmse_mm"]["test"]) < 1.1 * sigma_mm)
    test = contiguous_blocks(count, (0.7, 0.15, 0.15))["test"]
    free = model.free_run_mm(recording.commands_mm[test], recording.positions_mm[test])[2:]
    to_clean = np.sqrt(np.mean((free - (low_y + span_y * clean[test])[2:]) ** 2, axis=0))
    assert np.all(to_clean < sigma_mm / 5)


def test_blocks_are_contiguous_ordered_and_disjoint():
    blocks = contiguous_blocks(36_000, (0.7, 0.15, 0.15))
    assert blocks["train"] == slice(0, 25_200)
    assert blocks["validation"] == slice(25_200, 30_600)
    assert blocks["test"] == slice(30_600, 36_000)


def test_normaliser_round_trips_and_maps_extrema_to_0_and_1():
    rng = np.random.default_rng(5)
    u, y = rng.uniform(-8, 8, (100, 2)), rng.normal(0, 30, (100, 3))
    norm = Normaliser.fit(u, y)
    np.testing.assert_allclose(norm.y_mm(norm.y(y)), y)
    assert norm.u(u).min() == pytest.approx(0.0) and norm.u(u).max() == pytest.approx(1.0)
    constant = Normaliser.fit(np.zeros((5, 2)), np.ones((5, 3)))
    assert np.all(np.isfinite(constant.y(np.ones((5, 3)))))


def test_regressors_follow_the_delay_convention():
    structure = NarxStructure((1, 3), (2,), 4, 2, 3)
    u = np.arange(10.0)[:, None].repeat(2, axis=1)
    y = 100 + np.arange(10.0)[:, None].repeat(3, axis=1)
    z = regressor_matrix(structure, u, y)
    # First row is t = 3: u[2], u[0], y[1].
    np.testing.assert_array_equal(z[0], [2, 2, 0, 0, 101, 101, 101])


def _random_model(structure=SMALL, seed=6) -> NarxModel:
    rng = np.random.default_rng(seed)
    weights = NarxWeights.initial(structure, rng)
    weights.w1[:, 4:] *= 0.3
    norm = Normaliser(
        np.array([-8.0, -8.0]), np.array([8.0, 8.0]), np.array([-70, -70, -200.0]), np.array([70, 70, -160.0])
    )
    return NarxModel(structure, norm, weights, {"note": "test"})


def test_simulators_agree_with_the_free_run():
    model = _random_model()
    rng = np.random.default_rng(7)
    commands = rng.uniform(-8, 8, (60, 2))
    seeds = np.array([[0.0, 0.0, -200.0], [1.0, 0.0, -199.0]])
    free = model.free_run_mm(commands, seeds)
    single = NarxSimulator(model)
    single.reset(commands[:1], seeds)
    stepped = [single.step(c) for c in commands[1:-1]]
    np.testing.assert_allclose(stepped, free[2:], atol=1e-9)
    batch = BatchNarxSimulator(model, 3)
    batch.reset(np.broadcast_to(commands[:1], (3, 1, 2)), np.broadcast_to(seeds, (3, 2, 3)))
    for k, command in enumerate(commands[1:-1]):
        np.testing.assert_allclose(
            batch.step(np.broadcast_to(command, (3, 2))), np.broadcast_to(free[k + 2], (3, 3)), atol=1e-9
        )


@pytest.mark.parametrize("structure", [SMALL, NarxStructure((1, 3), (1, 2, 4), 6, 2, 3)])
def test_simulator_matches_the_regressor_free_run_used_in_training(structure):
    model = _random_model(structure)
    rng = np.random.default_rng(8)
    commands = rng.uniform(-8, 8, (50, 2))
    positions = model.normaliser.y_mm(rng.uniform(0.4, 0.6, (50, 3)))
    depth = structure.max_delay
    expected = free_run(model.weights, structure, model.normaliser.u(commands), model.normaliser.y(positions))
    simulated = model.free_run_mm(commands, positions[:depth])[depth:]
    np.testing.assert_allclose(simulated, model.normaliser.y_mm(expected), atol=1e-9)


def test_model_file_round_trips(tmp_path):
    model = _random_model()
    path = tmp_path / "model.npz"
    model.save(path)
    loaded = NarxModel.load(path)
    assert loaded.structure == model.structure
    np.testing.assert_array_equal(loaded.weights.flat, model.weights.flat)
    np.testing.assert_array_equal(loaded.normaliser.y_max, model.normaliser.y_max)
    assert loaded.metadata == {"note": "test"}


def test_model_file_of_another_version_is_refused(tmp_path):
    path = tmp_path / "model.npz"
    _random_model().save(path)
    with np.load(path) as archive:
        arrays = dict(archive)
    meta = json.loads(str(arrays["meta"]))
    meta["format_version"] = 7
    arrays["meta"] = np.array(json.dumps(meta))
    np.savez(path, **arrays)
    with pytest.raises(ModelFileError, match="version 7"):
        NarxModel.load(path)


def test_model_file_with_missing_fields_is_refused(tmp_path):
    path = tmp_path / "model.npz"
    np.savez(path, w1=np.zeros((2, 2)))
    with pytest.raises(ModelFileError, match=r"misses \['b1', 'b2', 'meta', 'w2'\]"):
        NarxModel.load(path)
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a zip")
    with pytest.raises(ModelFileError, match=r"garbage\.npz"):
        NarxModel.load(garbage)


def test_bad_structures_are_refused():
    with pytest.raises(ValueError, match="input_delays"):
        NarxStructure(input_delays=(0, 1))
    with pytest.raises(ValueError, match="repeat"):
        NarxStructure(feedback_delays=(1, 1))
