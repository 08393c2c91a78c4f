"""Two-stage NARX fit at the thesis's scale, for square-wave and multisine excitation.

For each excitation: record a 36,000-sample identification run, a 4,800-sample validation
run and a step run on the default twin; repair; fit both stages; validate. Prints fit wall
time (goal ≤ 5 min on 2 cores), free-run accuracy on the validation run (thesis: max error
< 20 % of range; aim < 10 %) and the step response of model vs plant, whose overshoot gap
shows how well each excitation captures the robot's (light) damping. Also times the
free-run Jacobian two ways (hand-written forward sensitivities vs ``torch.func.jacfwd``).

    python benchmarks/narx_fit.py [--json] [--samples 36000] [--data DIR]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from tdcr.plant import MujocoTwin, TwinConfig
from tdcr.sysid.collect import collect_run
from tdcr.sysid.excitation import ExcitationConfig
from tdcr.sysid.jacobians import free_run_normal_equations
from tdcr.sysid.recording import read_recording
from tdcr.sysid.repair import repair_recording
from tdcr.sysid.train import TrainConfig, identify
from tdcr.sysid.validate import step_comparison, validate


def recorded(folder: Path, name: str, excitation: ExcitationConfig, samples: int):
    path = folder / f"{name}.parquet"
    if not path.exists():
        collect_run(MujocoTwin(TwinConfig()), excitation, samples, path, kind=name)
    return repair_recording(read_recording(path))


def time_jacobians(model, recording, length: int = 300) -> dict[str, float]:
    """Seconds for the free-run Jacobian of ``length`` samples: forward sensitivities vs jacfwd."""
    import torch

    structure, weights = model.structure, model.weights
    u = model.normaliser.u(recording.commands_mm[:length])
    y = model.normaliser.y(recording.positions_mm[:length])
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--samples", type=int, default=36_000)
    parser.add_argument(
        "--data", type=Path, default=Path("runs/bench_narx"), help="where runs are recorded (reused)"
    )
    args = parser.parse_args()

    results: dict = {}
    models, validation_runs = {}, {}
    for kind in ("square", "multisine"):
        folder = args.data / kind
        folder.mkdir(parents=True, exist_ok=True)
        identification = recorded(folder, "identification", ExcitationConfig(kind=kind, seed=0), args.samples)
        validation_run = recorded(folder, "validation", ExcitationConfig(kind=kind, seed=1), 4_800)
        step_run = recorded(folder, "step", ExcitationConfig(kind="step", amplitude_mm=4.0), 200)
        started = time.perf_counter()
        model = identify(identification, TrainConfig(), progress=True)
        fit_seconds = time.perf_counter() - started
        model.save(folder / "model.npz")
        models[kind], validation_runs[kind] = model, validation_run
        checks = validate(model, validation_run).metrics()
        step = step_comparison(model, step_run).metrics()
        results[kind] = {
            "fit_seconds": fit_seconds,
            "stage1_seconds": model.metadata["seconds"]["stage1"],
            "stage1_epochs": model.metadata["stage1"]["epochs"],
            "stage2_epochs": model.metadata["stage2"]["epochs"],
            "stage2_stop": model.metadata["stage2"]["stop_reason"],
            "validation": checks,
            "step_overshoot_plant_percent": step["plant"]["overshoot_percent"],
            "step_overshoot_model_percent": step["model"]["overshoot_percent"],
            "step_damping_ratio_plant": step["plant"]["damping_ratio"],
            "step_damping_ratio_model": step["model"]["damping_ratio"],
            "step_rmse_mm": step["rmse_mm"],
        }
        if kind == "square":
            results["jacobian_timing"] = time_jacobians(model, identification)
    results["cross_validation_max_percent_of_range"] = {
        f"{trained}_model_on_{run}_run": validate(model, validation_runs[run]).metrics()[
            "free_run_max_error_percent_of_range"
        ]
        for trained, model in models.items()
        for run in validation_runs
    }
    results["cross_validation_rmse_mm"] = {
        f"{trained}_model_on_{run}_run": validate(model, validation_runs[run]).metrics()["free_run_rmse_mm"]
        for trained, model in models.items()
        for run in validation_runs
    }
    if args.json:
        print(json.dumps(results))
        return
    for kind in ("square", "multisine"):
        r = results[kind]
        v = r["validation"]
        print(
            f"[{kind}] fit {r['fit_seconds']:.0f} s (stage 1 {r['stage1_seconds']:.0f} s, "
            f"{r['stage1_epochs']} + {r['stage2_epochs']} epochs, stage 2: {r['stage2_stop']})"
        )
        print(
            "   free-run RMSE mm "
            + " ".join(f"{a}={v['free_run_rmse_mm'][a]:.2f}" for a in "xyz")
            + " | max % of range "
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
    for name, percent in results["cross_validation_max_percent_of_range"].items():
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
        f"{jac['forward_sensitivities_s']:.2f} s, torch.func.jacfwd {jac['torch_jacfwd_s']:.2f} s"
    )


if __name__ == "__main__":
    main()
