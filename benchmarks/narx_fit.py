"""Two-stage NARX fit at the thesis's scale, for square-wave and multisine excitation, old vs new.

For each excitation: record a 36,000-sample identification run, a 4,800-sample validation
run and a step run on the default twin; repair; fit both stages twice, with the library's
normal equations (compiled free run and sensitivities, structured one-step JᵀJ) and with a
copy of the previous implementation kept below (per-sample Python loop, dense Jacobians),
on the same machine in the same run; validate both. Prints fit wall time per stage old vs
new with the ratio (goal ≤ 60 s per fit on 2 cores), the free-run RMSE of both models on
the validation run (they should agree within 2 %), the CPU and the load average, then the
new model's accuracy (thesis: max error < 20 % of range; aim < 10 %) and its step response
against the plant, whose overshoot gap shows how well each excitation captures the robot's
(light) damping. Also times the free-run Jacobian two ways (forward sensitivities vs
``torch.func.jacfwd``).

    python benchmarks/narx_fit.py [--json] [--samples 36000] [--epochs N] [--kinds square multisine]
                                  [--no-baseline] [--quick] [--data DIR]

``--quick`` is a smoke run of a few seconds (1,500 samples, 2 epochs per stage, square only).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from unittest import mock

import numpy as np
from scipy.linalg import blas

from tdcr.plant import MujocoTwin, TwinConfig
from tdcr.sysid import train
from tdcr.sysid.collect import collect_run
from tdcr.sysid.excitation import ExcitationConfig
from tdcr.sysid.jacobians import TrainingError, free_run_normal_equations
from tdcr.sysid.network import NarxStructure, NarxWeights
from tdcr.sysid.recording import read_recording
from tdcr.sysid.repair import repair_recording
from tdcr.sysid.train import TrainConfig, identify
from tdcr.sysid.validate import step_comparison, validate

KINDS = ("square", "multisine")


# --- the previous implementation (the baseline), as it was before the compiled one ----------
# Dense (n, n_outputs, P) Jacobians into BLAS syrk for the one-step stage; a per-sample Python
# loop for the free run and its forward sensitivities; LU solves and an explicit inverse.
_CHUNK = 2000


def _old_parameter_slices(structure: NarxStructure) -> tuple[slice, slice, slice, slice]:
    n_in, hidden, n_out = structure.n_regressors, structure.hidden, structure.n_outputs
    ends = np.cumsum([hidden * n_in, hidden, n_out * hidden, n_out])
    return slice(0, ends[0]), slice(ends[0], ends[1]), slice(ends[1], ends[2]), slice(ends[2], ends[3])


def _old_output_jacobian(weights: NarxWeights, z: np.ndarray, structure: NarxStructure) -> np.ndarray:
    pre = z @ weights.w1.T + weights.b1
    active = pre > 0
    activation = np.where(active, pre, 0.0)
    n, hidden, n_out = len(z), structure.hidden, structure.n_outputs
    gain = weights.w2[None, :, :] * active[:, None, :]
    jacobian = np.zeros((n, n_out, structure.n_parameters))
    s_w1, s_b1, s_w2, s_b2 = _old_parameter_slices(structure)
    jacobian[:, :, s_w1] = (gain[:, :, :, None] * z[:, None, None, :]).reshape(n, n_out, -1)
    jacobian[:, :, s_b1] = gain
    for j in range(n_out):
        jacobian[:, j, s_w2.start + j * hidden : s_w2.start + (j + 1) * hidden] = activation
    jacobian[:, :, s_b2] = np.eye(n_out)
    return jacobian


def _old_accumulate(jtj: np.ndarray, jte: np.ndarray, jacobian: np.ndarray, errors: np.ndarray) -> None:
    jtj[:] = blas.dsyrk(1.0, jacobian, beta=1.0, c=jtj, trans=1, lower=0, overwrite_c=1)
    jte += jacobian.T @ errors


def _old_symmetrise(matrix: np.ndarray) -> np.ndarray:
    return np.triu(matrix) + np.triu(matrix, 1).T


class _OldSeriesParallelNormalEquations:
    """The previous ``series_parallel_normal_equations(weights, z, target, structure)``, behind
    the library's per-epoch interface."""

    def __init__(self, z, target, structure) -> None:
        self.z, self.target, self.structure = z, target, structure

    def __call__(self, weights):
        z, structure, p = self.z, self.structure, self.structure.n_parameters
        jtj, jte = np.zeros((p, p)), np.zeros(p)
        errors = weights.forward(z) - self.target
        for start in range(0, len(z), _CHUNK):
            stop = start + _CHUNK
            jacobian = _old_output_jacobian(weights, z[start:stop], structure).reshape(-1, p)
            _old_accumulate(jtj, jte, jacobian, errors[start:stop].ravel())
        return errors, _old_symmetrise(jtj), jte


def _old_free_run(weights, structure, u, y):
    n = structure.max_delay
    predicted = np.array(y, dtype=float)
    u_delays, y_delays = np.array(structure.input_delays), np.array(structure.feedback_delays)
    w1t, w2t = weights.w1.T, weights.w2.T
    with np.errstate(over="ignore", invalid="ignore"):
        for t in range(n, len(u)):
            z = np.concatenate([u[t - u_delays].ravel(), predicted[t - y_delays].ravel()])
            predicted[t] = np.maximum(z @ w1t + weights.b1, 0.0) @ w2t + weights.b2
    return predicted[n:]


def _old_free_run_normal_equations(weights, structure, u, y, keep_jacobian=False):
    depth, p = structure.max_delay, structure.n_parameters
    length, hidden, n_in, n_out = len(u), structure.hidden, structure.n_regressors, structure.n_outputs
    u_delays, y_delays = np.array(structure.input_delays), np.array(structure.feedback_delays)
    offset = structure.n_inputs * len(structure.input_delays)
    w1_feedback = weights.w1[:, offset + np.arange(n_out * len(y_delays))]
    window_rows = depth - y_delays
    s_w1, s_b1, s_w2, s_b2 = _old_parameter_slices(structure)
    predicted = np.array(y, dtype=float)
    history = np.zeros((2 * depth, n_out, p))
    through = np.zeros((n_out, depth, n_out))
    direct = np.zeros((n_out, p))
    direct[:, s_b2] = np.eye(n_out)
    direct_w1 = direct[:, s_w1].reshape(n_out, hidden, n_in)
    chunk = np.zeros((_CHUNK, n_out, p))
    chunk_errors = np.zeros((_CHUNK, n_out))
    jtj, jte = np.zeros((p, p)), np.zeros(p)
    errors = np.zeros((length - depth, n_out))
    jacobian = np.zeros((length - depth, n_out, p)) if keep_jacobian else None
    filled = 0
    for t in range(depth, length):
        z = np.concatenate([u[t - u_delays].ravel(), predicted[t - y_delays].ravel()])
        pre = weights.w1 @ z + weights.b1
        active = pre > 0
        activation = np.where(active, pre, 0.0)
        gain = weights.w2 * active
        np.multiply(gain[:, :, None], z[None, None, :], out=direct_w1)
        direct[:, s_b1] = gain
        for j in range(n_out):
            direct[j, s_w2.start + j * hidden : s_w2.start + (j + 1) * hidden] = activation
        through[:, window_rows, :] = (gain @ w1_feedback).reshape(n_out, len(y_delays), n_out)
        slot = (t - depth) % depth
        window = history[slot : slot + depth]
        total = direct + np.tensordot(through, window, axes=([1, 2], [0, 1]))
        history[slot] = total
        history[slot + depth] = total
        predicted[t] = activation @ weights.w2.T + weights.b2
        error = predicted[t] - y[t]
        errors[t - depth] = error
        if jacobian is not None:
            jacobian[t - depth] = total
        chunk[filled], chunk_errors[filled] = total, error
        filled += 1
        if filled == _CHUNK or t == length - 1:
            _old_accumulate(jtj, jte, chunk[:filled].reshape(-1, p), chunk_errors[:filled].ravel())
            filled = 0
    if not np.all(np.isfinite(errors)):
        raise TrainingError("the free run diverged (non-finite predictions)")
    return errors, _old_symmetrise(jtj), jte, None if jacobian is None else jacobian.reshape(-1, p)


def _old_free_run_sse(weights, structure, u, y) -> float:
    errors = _old_free_run(weights, structure, u, y) - y[structure.max_delay :]
    with np.errstate(over="ignore", invalid="ignore"):  # (as the library does now; no effect on the value)
        value = float(np.sum(errors**2))
    return value if np.isfinite(value) else float("inf")


def _old_solve(matrix: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    try:
        return np.linalg.solve(matrix, rhs)
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(matrix, rhs, rcond=None)[0]


def _old_trace_of_inverse(matrix: np.ndarray) -> float:
    return float(np.trace(np.linalg.inv(matrix)))


@contextlib.contextmanager
def previous_implementation() -> Iterator[None]:
    """:mod:`tdcr.sysid.train` running on the copy above instead of the library's functions."""
    with mock.patch.multiple(
        train,
        SeriesParallelNormalEquations=_OldSeriesParallelNormalEquations,
        free_run_normal_equations=_old_free_run_normal_equations,
        free_run_sse=_old_free_run_sse,
        _solve=_old_solve,
        _trace_of_inverse=_old_trace_of_inverse,
        FIT_BLAS_THREADS=None,  # BLAS threads as the environment sets them, as before
    ):
        yield


# --- the benchmark ---------------------------------------------------------------------------
def recorded(folder: Path, name: str, excitation: ExcitationConfig, samples: int):
    path = folder / f"{name}.parquet"
    if not path.exists():
        collect_run(MujocoTwin(TwinConfig()), excitation, samples, path, kind=name)
    return repair_recording(read_recording(path))


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``; ``platform.processor()`` elsewhere)."""
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def _cpu_timed(function, seconds: dict, key: str):
    """``function``, recording the process's CPU seconds (all threads) it took under ``key``."""

    def timed(*args, **kwargs):
        started = time.process_time()
        try:
            return function(*args, **kwargs)
        finally:
            seconds[key] = time.process_time() - started

    return timed


def timed_fit(recording, validation_run, config: TrainConfig) -> tuple[object, dict]:
    """Fit, then the fit's wall and CPU seconds per stage and the validation run's free-run RMSE (mm)."""
    cpu: dict[str, float] = {}
    stages = {
        "train_bayesian_lm": _cpu_timed(train.train_bayesian_lm, cpu, "stage1"),
        "train_closed_loop_lm": _cpu_timed(train.train_closed_loop_lm, cpu, "stage2"),
    }
    started, cpu_started = time.perf_counter(), time.process_time()
    with mock.patch.multiple(train, **stages):
        model = identify(recording, config)
    fit_seconds, fit_cpu = time.perf_counter() - started, time.process_time() - cpu_started
    seconds = model.metadata["seconds"]
    return model, {
        "fit_s": fit_seconds,
        "stage1_s": seconds["stage1"],
        "stage2_s": seconds["total"] - seconds["stage1"],
        "rest_s": fit_seconds - seconds["total"],
        "fit_cpu_s": fit_cpu,
        "stage1_cpu_s": cpu["stage1"],
        "stage2_cpu_s": cpu.get("stage2", 0.0),
        "stage1_epochs": model.metadata["stage1"]["epochs"],
        "stage2_epochs": model.metadata["stage2"]["epochs"] if model.metadata["stage2"] else 0,
        "stage2_stop": model.metadata["stage2"]["stop_reason"] if model.metadata["stage2"] else None,
        "validation_rmse_mm": validate(model, validation_run).metrics()["free_run_rmse_mm"],
    }


def time_jacobians(model, recording, length: int = 300) -> dict[str, float]:
    """Seconds for the free-run Jacobian of ``length`` samples: forward sensitivities vs jacfwd."""
    import torch

    structure, weights = model.structure, model.weights
    u = model.normaliser.u(recording.commands_mm[:length])
    y = model.normaliser.y(recording.positions_mm[:length])
    free_run_normal_equations(weights, structure, u[:50], y[:50])  # compiled (or loaded) first
    started = time.perf_counter()
    free_run_normal_equations(weights, structure, u, y, keep_jacobian=True)
    sensitivities = time.perf_counter() - started

    ut, yt = torch.tensor(u), torch.tensor(y)
    n_in, hidden = structure.n_regressors, structure.hidden

    def run(theta):
        w1 = theta[: hidden * n_in].reshape(hidden, n_in)
        b1 = theta[hidden * n_in : hidden * (n_in + 1)]
        w2 = theta[hidden * (n_in + 1) : hidden * (n_in + 4)].reshape(3, hidden)
        b2 = theta[-3:]
        predicted = [yt[i] for i in range(structure.max_delay)]
        for t in range(structure.max_delay, length):
            z = torch.cat(
                [ut[t - d] for d in structure.input_delays]
                + [predicted[t - d] for d in structure.feedback_delays]
            )
            predicted.append(torch.relu(w1 @ z + b1) @ w2.T + b2)
        return torch.stack(predicted[structure.max_delay :]).reshape(-1)

    started = time.perf_counter()
    torch.func.jacfwd(run)(torch.tensor(weights.flat))
    return {
        "samples": length,
        "forward_sensitivities_s": sensitivities,
        "torch_jacfwd_s": time.perf_counter() - started,
    }


def print_report(results: dict) -> None:
    machine = results["machine"]
    print(
        f"CPU: {machine['cpu']} ({machine['cores']} cores); load average before "
        + " ".join(f"{x:.2f}" for x in machine["load_before"])
        + ", after "
        + " ".join(f"{x:.2f}" for x in machine["load_after"])
    )
    for kind in results["kinds"]:
        r = results[kind]
        new, old = r["new"], r.get("old")
        print(f"[{kind}] {r['samples']} samples, epochs cap {r['epochs_cap']}")
        header = f"   {'seconds (wall)':<22}{'old':>9}{'new':>9}{'old/new':>9}"
        print(header + f"   {'CPU s old':>9}{'new':>9}   epochs old / new")
        for label, key, epochs in (
            ("stage 1 (trainbr)", "stage1", "stage1_epochs"),
            ("stage 2 (closed loop)", "stage2", "stage2_epochs"),
            ("fit (total)", "fit", None),
        ):
            wall, cpu = f"{key}_s", f"{key}_cpu_s"
            row = f"   {label:<22}" + (f"{old[wall]:>9.2f}" if old else f"{'-':>9}") + f"{new[wall]:>9.2f}"
            row += f"{old[wall] / new[wall]:>8.2f}x" if old else f"{'-':>9}"
            row += f"   {old[cpu]:>9.1f}" if old else f"   {'-':>9}"
            row += f"{new[cpu]:>9.1f}"
            if epochs:
                row += f"   {old[epochs] if old else '-'} / {new[epochs]}"
            else:
                row += f"   (of which RMSE per block etc. {new['rest_s']:.2f} s new)"
            print(row)
        for name, fit in (("old", old), ("new", new)):
            if fit:
                print(
                    f"   free-run RMSE mm {name} "
                    + " ".join(f"{a}={fit['validation_rmse_mm'][a]:.3f}" for a in "xyz")
                )
        if old:
            print(
                "   RMSE new vs old % "
                + " ".join(f"{a}={r['rmse_change_percent'][a]:+.2f}" for a in "xyz")
                + f" (stage 2 stop: old '{old['stage2_stop']}', new '{new['stage2_stop']}')"
            )
        v = r["validation"]
        print(
            "   new model: max % of range "
            + " ".join(f"{a}={v['free_run_max_error_percent_of_range'][a]:.1f}" for a in "xyz")
            + " | bias mm "
            + " ".join(f"{a}={v['free_run_mean_error_mm'][a]:+.2f}" for a in "xyz")
        )
        print(
            f"   step overshoot plant {r['step_overshoot_plant_percent']:.1f} % vs model "
            f"{r['step_overshoot_model_percent']:.1f} %; ζ plant {r['step_damping_ratio_plant']:.3f} "
            f"vs model {r['step_damping_ratio_model'] or float('nan'):.3f}; "
            f"step RMSE {r['step_rmse_mm']:.2f} mm"
        )
    for name, percent in results.get("cross_validation_max_percent_of_range", {}).items():
        rmse = results["cross_validation_rmse_mm"][name]
        print(
            f"   {name}: max % of range "
            + " ".join(f"{a}={percent[a]:.1f}" for a in "xyz")
            + " | RMSE mm "
            + " ".join(f"{a}={rmse[a]:.2f}" for a in "xyz")
        )
    jac = results["jacobian_timing"]
    print(
        f"free-run Jacobian of {jac['samples']} samples: forward sensitivities "
        f"{jac['forward_sensitivities_s']:.3f} s, torch.func.jacfwd {jac['torch_jacfwd_s']:.2f} s"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--samples", type=int, default=36_000, help="identification run length")
    parser.add_argument("--validation-samples", type=int, default=4_800)
    parser.add_argument(
        "--epochs", type=int, default=None, help="cap on both stages' epochs (default: config's)"
    )
    parser.add_argument("--kinds", nargs="+", choices=KINDS, default=list(KINDS))
    parser.add_argument("--no-baseline", action="store_true", help="skip the previous implementation's fit")
    parser.add_argument("--quick", action="store_true", help="smoke run: 1500 samples, 2 epochs, square")
    parser.add_argument(
        "--data", type=Path, default=Path("runs/bench_narx"), help="where runs are recorded (reused)"
    )
    args = parser.parse_args()
    if args.quick:
        args.samples, args.validation_samples, args.epochs, args.kinds = 1_500, 600, 2, ["square"]
    config = TrainConfig()
    if args.epochs is not None:
        config = replace(config, br_epochs=args.epochs, lm_epochs=args.epochs)

    results: dict = {
        "kinds": args.kinds,
        "machine": {"cpu": cpu_model(), "cores": os.cpu_count(), "load_before": list(os.getloadavg())},
    }
    models, validation_runs = {}, {}
    for kind in args.kinds:
        folder = args.data / f"{kind}_{args.samples}" if args.samples != 36_000 else args.data / kind
        folder.mkdir(parents=True, exist_ok=True)
        identification = recorded(folder, "identification", ExcitationConfig(kind=kind, seed=0), args.samples)
        validation_run = recorded(
            folder, "validation", ExcitationConfig(kind=kind, seed=1), args.validation_samples
        )
        step_run = recorded(folder, "step", ExcitationConfig(kind="step", amplitude_mm=4.0), 200)
        channels = identification.channels
        structure = replace(config.structure, n_inputs=channels.n_commands, n_outputs=channels.n_outputs)
        free_run_normal_equations(  # compile (or load) the kernels outside the timings
            NarxWeights.initial(structure, np.random.default_rng(0)),
            structure,
            np.zeros((20, channels.n_commands)),
            np.zeros((20, channels.n_outputs)),
        )
        model, new = timed_fit(identification, validation_run, config)
        entry = {"samples": args.samples, "epochs_cap": [config.br_epochs, config.lm_epochs], "new": new}
        if not args.no_baseline:
            with previous_implementation():
                _, old = timed_fit(identification, validation_run, config)
            entry["old"] = old
            entry["rmse_change_percent"] = {
                a: 100 * (new["validation_rmse_mm"][a] / old["validation_rmse_mm"][a] - 1) for a in "xyz"
            }
        model.save(folder / "model.npz")
        models[kind], validation_runs[kind] = model, validation_run
        step = step_comparison(model, step_run).metrics()
        entry |= {
            "validation": validate(model, validation_run).metrics(),
            "step_overshoot_plant_percent": step["plant"]["overshoot_percent"],
            "step_overshoot_model_percent": step["model"]["overshoot_percent"],
            "step_damping_ratio_plant": step["plant"]["damping_ratio"],
            "step_damping_ratio_model": step["model"]["damping_ratio"],
            "step_rmse_mm": step["rmse_mm"],
        }
        results[kind] = entry
        if "jacobian_timing" not in results:
            results["jacobian_timing"] = time_jacobians(model, identification)
    if len(models) > 1:
        checks = {
            f"{trained}_model_on_{run}_run": validate(model, validation_runs[run]).metrics()
            for trained, model in models.items()
            for run in validation_runs
        }
        results["cross_validation_max_percent_of_range"] = {
            name: metrics["free_run_max_error_percent_of_range"] for name, metrics in checks.items()
        }
        results["cross_validation_rmse_mm"] = {
            name: metrics["free_run_rmse_mm"] for name, metrics in checks.items()
        }
    results["machine"]["load_after"] = list(os.getloadavg())
    if args.json:
        print(json.dumps(results))
    else:
        print_report(results)


if __name__ == "__main__":
    main()
