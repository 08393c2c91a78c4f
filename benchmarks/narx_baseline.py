"""Our NARX network vs an outside baseline, SysIdentPy's polynomial NARX (FROLS), in free run.

Same data for both: the identification run fits the baseline (one FROLS model per output
axis x, y, z, MISO with both tendon commands), the validation run (recorded after a reset)
is predicted in free run (infinity-step: the model's own outputs fed back), both seeded
with the first ``max_delay`` measured samples, which are skipped in the scores. Per axis:
RMSE (mm), max |error| as % of the axis's range (our training extrema,
``model.normaliser.y_range_mm``) and mean error (bias, predicted − measured, mm); plus fit
wall times (ours: ``model.metadata["seconds"]["total"]``, as logged when it was trained, so
it reflects that machine's load then; ours trains on the first 70 % of the identification
run with early stopping on the next 15 %, the baseline fits all of it).

Baseline settings: polynomial basis of degree 2 (and 1), the same candidate lags as our
network (``model.structure``), a fixed number of terms (``--terms``, default 20; AIC keeps
falling up to the last term tried on 36,000 samples, so it would only pick the cap), FROLS
with ordinary least squares, on raw mm (no normalisation: min–max or z-score scaling
changed free-run RMSE by ≤ 0.1 mm on x and y and did not help z).

SysIdentPy 0.9.0 requires numpy<=2.3.5 while the project pins 2.4.6, and does not just
over-declare: numpy 2.4 removed ``np.in1d``, which its ``SimulateNARMAX`` calls (FROLS itself
runs under 2.4.6 with the same results, but 17 more of its own tests fail). So it lives
in its own venv with numpy 2.3.5 and only the packages that loading the data needs (no
tdcr install, so no torch and no build files in the tree; tdcr comes from PYTHONPATH).
Setup, once, from the repository root (bash):

    python3 -m venv .venv-baseline && echo '*' > .venv-baseline/.gitignore
    .venv-baseline/bin/pip install -c <(grep -v '^numpy==' constraints.txt) \\
        numpy==2.3.5 sysidentpy==0.9.0 mujoco pyarrow

Run, from the repository root:

    PYTHONPATH=. .venv-baseline/bin/python benchmarks/narx_baseline.py [--json] [--data DIR]
        [--degrees 1,2] [--terms 20]

``--degrees ''`` scores our model alone, which needs no SysIdentPy (any venv).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from types import SimpleNamespace
from typing import TYPE_CHECKING

import numpy as np

from tdcr.sysid.narx import NarxModel
from tdcr.sysid.recording import Recording, read_recording
from tdcr.sysid.repair import repair_recording

if TYPE_CHECKING:
    from sysidentpy.model_structure_selection import FROLS

AXES = ("x", "y", "z")


def sysidentpy() -> SimpleNamespace:
    """The SysIdentPy classes the baseline uses; without SysIdentPy the script stops, saying how
    to set it up (the project's own venv has none: numpy pin conflict)."""
    try:
        from sysidentpy.basis_function import Polynomial
        from sysidentpy.model_structure_selection import FROLS
        from sysidentpy.parameter_estimation import LeastSquares
        from sysidentpy.utils.display_results import results
    except ImportError as error:
        raise SystemExit(f"{error}: run this with .venv-baseline (setup: this file's docstring)") from error
    return SimpleNamespace(
        Polynomial=Polynomial, FROLS=FROLS, LeastSquares=LeastSquares, regressor_table=results
    )


def load(folder: Path) -> tuple[Recording, Recording, NarxModel]:
    """Repaired identification and validation runs and our trained model from ``folder``."""
    identification = repair_recording(read_recording(folder / "identification.parquet"))
    validation = repair_recording(read_recording(folder / "validation.parquet"))
    return identification, validation, NarxModel.load(folder / "model.npz")


def scores(predicted_mm: np.ndarray, measured_mm: np.ndarray, range_mm: np.ndarray, skip: int) -> dict:
    """Per-axis RMSE (mm), max |error| as % of ``range_mm`` and bias (mm), skipping ``skip`` seeds."""
    error = predicted_mm[skip:] - measured_mm[skip:]
    return {
        "rmse_mm": np.sqrt(np.mean(error**2, axis=0)).tolist(),
        "max_error_pct_range": (100 * np.abs(error).max(axis=0) / range_mm).tolist(),
        "bias_mm": error.mean(axis=0).tolist(),
    }


def fit_frols(
    commands_mm: np.ndarray, position_mm: np.ndarray, model: NarxModel, degree: int, n_terms: int
) -> tuple[FROLS, float]:
    """One FROLS polynomial NARX for one output axis, and its fit wall time (s).

    SysIdentPy's lags count back from the predicted row k: ``x1(k-1)`` is row k-1 of ``X``
    and ``y(k-1)`` row k-1 of ``y``; an int ``xlag``/``ylag`` of n means lags 1..n, there is
    no lag 0 unless listed. That is our convention (row t's command produced reading t+1, so
    y[t] = f(u[t-1..t-10], y[t-1..t-10])) with ``X = commands_mm`` and ``y = positions_mm``
    unshifted. For two inputs ``xlag`` must be a nested list of lags per input: a flat
    ``[10, 10]`` builds only lag 10 into the data matrix yet names the terms as lags 1..10
    (checked on a synthetic system, SysIdentPy 0.9.0), so the lags are spelled out.
    """
    api = sysidentpy()
    input_lags = list(model.structure.input_delays)
    frols = api.FROLS(
        xlag=[input_lags, input_lags],
        ylag=list(model.structure.feedback_delays),
        basis_function=api.Polynomial(degree=degree),
        estimator=api.LeastSquares(),
        order_selection=False,
        n_terms=n_terms,
        model_type="NARMAX",  # with LeastSquares and no noise terms this is a NARX
    )
    started = time.perf_counter()
    frols.fit(X=commands_mm, y=position_mm[:, None])
    return frols, time.perf_counter() - started


def free_run_frols(frols: FROLS, commands_mm: np.ndarray, seeds_mm: np.ndarray, length: int) -> np.ndarray:
    """Free-run prediction of one axis over ``length`` rows from the measured ``seeds_mm``.

    Rows after the seeds are NaN, so nothing measured can leak into the simulation; the
    seeds come back unchanged as the first rows (``steps_ahead=None`` is the free run).
    """
    y = np.full((length, 1), np.nan)
    y[: len(seeds_mm), 0] = seeds_mm
    predicted = frols.predict(X=commands_mm, y=y, steps_ahead=None)[:, 0]
    if np.isnan(predicted[len(seeds_mm) :]).any():
        raise RuntimeError("SysIdentPy read past the seeds (NaN in its free run)")
    return predicted


def baseline(
    identification: Recording, validation: Recording, model: NarxModel, degree: int, n_terms: int
) -> dict:
    """Fit the three per-axis FROLS models of ``degree``, free-run the validation run, score."""
    seeds = model.structure.max_delay
    predicted = np.empty_like(validation.positions_mm)
    fit_s, run_s, terms = [], 0.0, {}
    for axis, name in enumerate(AXES):
        frols, seconds = fit_frols(
            identification.commands_mm, identification.positions_mm[:, axis], model, degree, n_terms
        )
        fit_s.append(seconds)
        started = time.perf_counter()
        predicted[:, axis] = free_run_frols(
            frols, validation.commands_mm, validation.positions_mm[:seeds, axis], len(validation)
        )
        run_s += time.perf_counter() - started
        table = sysidentpy().regressor_table(
            frols.final_model, frols.theta, frols.err, frols.n_terms, dtype="sci"
        )
        terms[name] = [f"{theta} {regressor}" for regressor, theta, _ in table]
    return {
        "name": f"SysIdentPy FROLS, degree {degree}, {n_terms} terms/axis",
        "fit_s": sum(fit_s),
        "fit_s_per_axis": fit_s,
        "free_run_s": run_s,
        **scores(predicted, validation.positions_mm, model.normaliser.y_range_mm, seeds),
        "terms": terms,
    }


def ours(validation: Recording, model: NarxModel) -> dict:
    """Free-run our network on the validation run, score; fit time from its metadata."""
    seeds = model.structure.max_delay
    started = time.perf_counter()
    predicted = model.free_run_mm(validation.commands_mm, validation.positions_mm[:seeds])
    run_s = time.perf_counter() - started
    return {
        "name": f"ours: NARX, {model.structure.hidden} hidden",
        "fit_s": model.metadata["seconds"]["total"],
        "free_run_s": run_s,
        **scores(predicted, validation.positions_mm, model.normaliser.y_range_mm, seeds),
    }


def print_table(results: dict[str, dict]) -> None:
    """One row per model, then the baseline's RMSE as a multiple of ours, per axis."""
    metrics = [(f"{metric} {axis}", 9) for metric in ("RMSE", "max%", "bias") for axis in AXES]
    columns = [("fit s", 8), *metrics]
    print(f"{'model (free run, validation)':<42}" + "".join(f"{title:>{width}}" for title, width in columns))
    for entry in results.values():
        values = entry["rmse_mm"] + entry["max_error_pct_range"] + entry["bias_mm"]
        print(f"{entry['name']:<42}{entry['fit_s']:>8.1f}" + "".join(f"{value:>9.2f}" for value in values))
    print("RMSE and bias (mean error) in mm; max% = max |error| as % of the axis's training range.")
    reference = np.array(results["ours"]["rmse_mm"])
    for key, entry in results.items():
        if key != "ours":
            ratios = np.array(entry["rmse_mm"]) / reference
            pairs = ", ".join(f"{axis} {ratio:.2f}" for axis, ratio in zip(AXES, ratios, strict=True))
            print(f"RMSE {key} / ours: {pairs}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument(
        "--data",
        type=Path,
        default=Path("runs/bench_narx/square"),
        help="folder with identification.parquet, validation.parquet and model.npz",
    )
    parser.add_argument(
        "--degrees", default="1,2", help="baseline polynomial degrees, comma-separated ('': no baseline)"
    )
    parser.add_argument("--terms", type=int, default=20, help="FROLS terms per axis model")
    args = parser.parse_args()
    degrees = [int(text) for text in args.degrees.split(",") if text.strip()]
    if degrees:
        sysidentpy()  # stop before any work when it is missing

    identification, validation, model = load(args.data)
    results = {"ours": ours(validation, model)}
    for degree in degrees:
        results[f"frols_degree{degree}"] = baseline(identification, validation, model, degree, args.terms)
    if args.json:
        print(
            json.dumps(
                {
                    "data": str(args.data),
                    "identification_samples": len(identification),
                    "validation_samples": len(validation),
                    "skipped_seeds": model.structure.max_delay,
                    "range_mm": model.normaliser.y_range_mm.tolist(),
                    "models": results,
                }
            )
        )
        return
    print_table(results)


if __name__ == "__main__":
    main()
