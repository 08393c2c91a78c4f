"""System identification for any system: widths from the data, a plain-array entry point.

The endoscope has 2 inputs and 3 outputs; a single-input single-output plant and a
3-input, 2-output system go through the same fit, simulators and model file.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.signal import lfilter

from tdcr.cli import main
from tdcr.plant.correlation import CrossCorrelation, correlations
from tdcr.sysid.analysis import choose_delays
from tdcr.sysid.narx import BatchNarxSimulator, ModelFileError, NarxModel, NarxSimulator
from tdcr.sysid.network import NarxStructure, NarxWeights, Normaliser
from tdcr.sysid.recording import read_recording
from tdcr.sysid.train import TrainConfig, TrainingError, identify_arrays, shortest_run, smallest_block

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


def test_model_files_without_widths_are_refused(tmp_path):
    """A file that does not say its widths is refused (no width is assumed)."""
    u, y, _ = teacher_run(2, 3, length=600, seed=3, noise=SIGMA)
    model = identify_arrays(u, y, TrainConfig(structure=NarxStructure(DELAYS, DELAYS, 4), br_epochs=2))
    model.save(tmp_path / "model.npz")
    with np.load(tmp_path / "model.npz") as archive:
        arrays = {name: archive[name] for name in archive.files}
    meta = json.loads(str(arrays["meta"]))
    del meta["structure"]["n_inputs"], meta["structure"]["n_outputs"]
    arrays["meta"] = np.array(json.dumps(meta))
    np.savez(tmp_path / "old.npz", **arrays)
    with pytest.raises(ModelFileError, match=r"misses or has a bad field \('n_inputs'\)"):
        NarxModel.load(tmp_path / "old.npz")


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
    # delays 1..10 in 70 / 15 / 15 % blocks: 205 samples leave 144, 31, 30 (= 3 × 10, refused);
    # 206 leave 144, 31, 31, and every longer run holds more. In 70 / 20 / 10 % blocks the
    # rounding refuses 303–305 and 308 after taking 302: the floor is 309
    assert shortest_run(TrainConfig()) == 206
    assert shortest_run(TrainConfig(split=(0.7, 0.2, 0.1))) == 309
    assert smallest_block(302, (0.7, 0.2, 0.1)) == 31 and smallest_block(308, (0.7, 0.2, 0.1)) == 30
    with pytest.raises(TrainingError, match="smallest block has 30 samples; record at least 206"):
        identify_arrays(np.zeros((205, 2)), np.zeros((205, 3)), TrainConfig())
    short = np.random.default_rng(0).uniform(0, 1, (206, 2))
    fit = TrainConfig(br_epochs=0, closed_loop=False)
    assert identify_arrays(short, short[:, :1] + short[:, 1:], fit).structure.n_outputs == 1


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


def other_system_recording(path, u: np.ndarray, y: np.ndarray, kind: str) -> None:
    """A run of a system that is not a tendon robot, written as a CSV table (times in s,
    commands in V, outputs in rad) and imported by `tdcr sysid import`: no tendons, its own
    names and units."""
    table = path.with_suffix(".csv")
    header = ["t", *(f"voltage{i}" for i in range(u.shape[1])), *(f"angle{j}" for j in range(y.shape[1]))]
    rows = np.column_stack([np.arange(len(u)) * 0.01, u, y])
    np.savetxt(table, rows, delimiter=",", header=",".join(header), comments="", fmt="%.17g")
    options = [f"--command=voltage{i}:V" for i in range(u.shape[1])]
    options += [f"--output=angle{j}:rad" for j in range(y.shape[1])]
    argv = ["sysid", "import", str(table), "--out", str(path), "--time", "t", "--kind", kind, *options]
    assert main(argv) == 0


@pytest.mark.parametrize(("n_inputs", "n_outputs"), [(1, 1), (3, 2)])
def test_sysid_commands_identify_other_systems_from_files(tmp_path, capsys, n_inputs, n_outputs):
    """`tdcr sysid analyze / identify --delays auto / validate` on recordings of a known NARX
    system of other widths, names and units. The teacher's delays are 1 and 2, so the rule
    must reach at least 2 input delays; the identified model's free run over a separate
    noise-free run is within the equation noise σ of it (as ``identify_arrays`` reaches)."""
    u, y, _ = teacher_run(n_inputs, n_outputs, length=4000, seed=0, noise=SIGMA)
    u_val, _, clean_val = teacher_run(n_inputs, n_outputs, length=1500, seed=1, noise=0.0)
    other_system_recording(tmp_path / "ident.parquet", u, y, "identification")
    other_system_recording(tmp_path / "val.parquet", u_val, clean_val, "validation")
    capsys.readouterr()

    def run(*args: str) -> dict:
        assert main([*args, "--json"]) == 0
        return json.loads(capsys.readouterr().out)

    analysis = run("sysid", "analyze", str(tmp_path / "ident.parquet"), "--out", str(tmp_path))
    assert set(analysis["peak_lag_samples"]) == {
        f"voltage{i}_to_angle{j}" for i in range(n_inputs) for j in range(n_outputs)
    }
    model_path = tmp_path / "model.npz"
    options = ["--hidden", "10", "--br-epochs", "150", "--lm-epochs", "10"]
    ident = str(tmp_path / "ident.parquet")
    identified = run("sysid", "identify", ident, "--out", str(model_path), "--delays", "auto", *options)
    suggested = analysis["suggested_delays"]
    assert identified["delay_choice"] == suggested
    assert identified["delays"]["input"] == list(range(1, suggested["input_delays"][1] + 1))
    assert len(identified["delays"]["input"]) >= 2
    assert set(identified["free_run_rmse_mm"]["test"]) == {f"angle{j}" for j in range(n_outputs)}
    validation = run(
        "sysid", "validate", str(model_path), str(tmp_path / "val.parquet"), "--out", str(tmp_path)
    )
    assert validation["units"] == {f"angle{j}": "rad" for j in range(n_outputs)}
    assert max(validation["free_run_rmse_mm"].values()) < SIGMA
    assert NarxModel.load(model_path).channels.command_names == tuple(f"voltage{i}" for i in range(n_inputs))


def test_a_run_of_another_system_is_refused_by_the_model(tmp_path, capsys):
    u, y, _ = teacher_run(1, 1, length=800, seed=0, noise=SIGMA)
    other_system_recording(tmp_path / "ident.parquet", u, y, "identification")
    u3, y2, _ = teacher_run(3, 2, length=400, seed=1, noise=SIGMA)
    other_system_recording(tmp_path / "other.parquet", u3, y2, "validation")
    model = tmp_path / "model.npz"
    argv = ["sysid", "identify", str(tmp_path / "ident.parquet"), "--out", str(model), "--delays", "2"]
    assert main([*argv, "--br-epochs", "2", "--lm-epochs", "0"]) == 0
    capsys.readouterr()
    assert (
        main(["sysid", "validate", str(model), str(tmp_path / "other.parquet"), "--out", str(tmp_path)]) == 2
    )
    error = capsys.readouterr().err.strip()
    assert "commands are ['voltage0', 'voltage1', 'voltage2'] but the model's are ['voltage0']" in error
    assert len(error.splitlines()) == 1


def lagged_first_order(delay: int, pole: float, length: int, seed: int) -> CrossCorrelation:
    """y[t] = pole·y[t−1] + (1 − pole)·u[t − delay] driven by white u: corr(u[k], y[k+lag]) is
    0 below ``delay`` and ∝ pole^(lag − delay) above (peak at ``delay``); y's autocorrelation
    is pole^lag (an AR(1) process)."""
    u = np.random.default_rng(seed).normal(size=length)
    y = np.concatenate([np.zeros(delay), lfilter([1 - pole], [1, -pole], u[:-delay])])
    return correlations(u[:, None], y[:, None], 40, ("u",), ("y",))


def test_delays_auto_reaches_the_input_peak_and_the_output_memory():
    """Delay 12, pole 0.9: the input peak is at lag 12, so inputs 1..12; the autocorrelation
    0.9^lag is above 1/e up to lag 9 (0.9^9 = 0.387, 0.9^10 = 0.349), so feedback 1..9. The
    sampling error of an AR(1) autocorrelation over N samples is about
    √((1 + 0.81)/(1 − 0.81)/N) = 0.0049 at N = 400,000: a quarter of the 0.019 margin on
    either side of 1/e. A white output (pole 0) has no memory: feedback 1..1."""
    choice = choose_delays(lagged_first_order(12, 0.9, 400_000, seed=0))
    assert choice.input_delays == tuple(range(1, 13))
    assert choice.feedback_delays == tuple(range(1, 10))
    assert choice.reasons["autocorrelation_memory_samples"] == {"y": 9}
    white = choose_delays(lagged_first_order(5, 0.0, 400_000, seed=1))
    assert (white.input_delays, white.feedback_delays) == (tuple(range(1, 6)), (1,))
    # Feedback never reaches past the inputs: a slow output (pole 0.99) with a short delay.
    slow = choose_delays(lagged_first_order(3, 0.99, 400_000, seed=2))
    assert (slow.input_reach, slow.feedback_reach) == (3, 3)


def test_import_marks_empty_outputs_invalid_and_refuses_unknown_columns(tmp_path, capsys):
    table = tmp_path / "run.csv"
    table.write_text("u,y\n0.5,1.0\n0.25,\n0.0,nan\n-0.5,2.0\n")
    out = tmp_path / "run.parquet"
    assert main(["sysid", "import", str(table), "--out", str(out), "--rate", "50", "--command", "u",
                 "--output", "y:mm", "--json"]) == 0  # fmt: skip
    assert json.loads(capsys.readouterr().out)["invalid_fraction"] == 0.5
    recording = read_recording(out)
    np.testing.assert_array_equal(recording.valid, [True, False, False, True])
    np.testing.assert_array_equal(recording.time_s, np.arange(4) / 50)
    assert recording.channels.output_names == ("y",) and recording.metadata["rate_hz"] == 50
    again = ["sysid", "import", str(table), "--out", str(tmp_path / "x.parquet"), "--rate", "50"]
    assert main([*again, "--command", "volts", "--output", "y"]) == 2
    assert "no column 'volts' (it has ['u', 'y'])" in capsys.readouterr().err
    assert not (tmp_path / "x.parquet").exists()
