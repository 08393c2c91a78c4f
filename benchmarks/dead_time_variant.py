"""The thesis's observables on the default twin and on the dead-time variant, side by side.

The default twin puts 0.175 s of pure delay behind every command (``transport_delay_s``) so
that, with the motor's 0.06 s lag and the backbone, the command→tip cross-correlation peaks
at the thesis's 11 samples (fig. 3.8). The thesis's hardware implies much less dead time
(about 0.05 s: ``docs/dead-time.md``); the variant (``examples/thesis_dead_time.json`` by
default) keeps that dead time and reaches the same peak with more dynamic lag instead. This
script measures both twins with the fidelity report's own analyses
(:mod:`tdcr.plant.characterise`, the same functions ``tdcr plant characterise`` runs) and
prints one row per observable:

  * cross-correlation: plant lag (samples, A→x) and its peak correlation;
  * step response (4 mm on pair A/D): overshoot, ringing frequency, damping ratio, peak and
    settling time;
  * creep (thesis fig. 4.1, 1 h hold at (8, 0) mm): rest shift with creep alone;
  * static map (±8 mm): lateral range and rise at the limit;
  * hysteresis: loop area with tendon friction.

Rerun it whenever the twin's physics changes (e.g. the hinge placement): the variant may
need a retune to keep the 11-sample peak.

    python benchmarks/dead_time_variant.py [--variant FILE] [--analyses a,b,...]
        [--samples 2400] [--json]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from tdcr.plant import TwinConfig
from tdcr.plant.characterise import creep_experiment, hysteresis_loop, static_map
from tdcr.plant.correlation import cross_correlation
from tdcr.plant.step_response import step_response

VARIANT = Path(__file__).resolve().parents[1] / "examples" / "thesis_dead_time.json"
ANALYSES = ("cross_correlation", "step_response", "creep", "static_map", "hysteresis")
"""Every analysis this script can run, in the order it prints them."""


def observables(config: TwinConfig, analyses: tuple[str, ...], samples: int) -> dict[str, float | None]:
    """The observables of ``config`` from the chosen ``analyses``."""
    row: dict[str, float | None] = {
        "transport_delay_s": config.transport_delay_s,
        "motor_timeconst_s": config.motor_timeconst_s,
    }
    if "cross_correlation" in analyses:
        metrics = cross_correlation(config, n_samples=samples).metrics()
        row["plant_lag_samples"] = metrics["plant_lag_samples"]
        row["peak_correlation"] = metrics["peak_correlation"]
    if "step_response" in analyses:
        metrics = step_response(config).metrics()
        for key in (
            "overshoot_percent",
            "oscillation_hz",
            "damping_ratio",
            "peak_time_s",
            "settling_time_5pct_s",
        ):
            row[key] = metrics[key]
    if "creep" in analyses:
        row["creep_rest_shift_mm"] = creep_experiment(config).metrics()["rest_shift_creep_only_mm"]
    if "static_map" in analyses:
        metrics = static_map(config).metrics()
        row["lateral_max_mm"] = metrics["lateral_range_mm"][1]
        row["rise_at_limit_mm"] = metrics["rise_at_limit_mm"]
    if "hysteresis" in analyses:
        row["loop_area_mm2"] = hysteresis_loop(config).metrics()["loop_area_with_friction_mm2"]
    return row


def table(rows: dict[str, dict[str, float | None]]) -> str:
    """Markdown table: one row per observable, one column per twin."""
    names = list(rows)
    keys = list(next(iter(rows.values())))
    lines = ["| observable | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    for key in keys:
        cells = []
        for name in names:
            value = rows[name].get(key)
            cells.append("—" if value is None else f"{value:.3g}" if isinstance(value, float) else str(value))
        lines.append(f"| {key} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--variant", type=Path, default=VARIANT, help="TwinConfig JSON of the variant")
    parser.add_argument(
        "--analyses", default=",".join(ANALYSES), help=f"comma-separated subset of {', '.join(ANALYSES)}"
    )
    parser.add_argument(
        "--samples", type=int, default=2400, help="square-wave samples of the cross-correlation"
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    args = parser.parse_args()
    analyses = tuple(name for name in args.analyses.split(",") if name)
    unknown = sorted(set(analyses) - set(ANALYSES))
    if unknown:
        parser.error(f"unknown analyses {unknown}; choose from {', '.join(ANALYSES)}")
    started = time.perf_counter()
    variant_fields = json.loads(args.variant.read_text())
    rows = {
        "default": observables(TwinConfig(), analyses, args.samples),
        args.variant.stem: observables(TwinConfig.load(args.variant), analyses, args.samples),
    }
    result = {
        "variant_file": str(args.variant),
        "variant_fields": variant_fields,
        "thesis": {"plant_lag_samples": 11, "step": "rings, less damped than the NARX model (fig. 4.4)"},
        "twins": rows,
        "wall_s": time.perf_counter() - started,
    }
    if args.json:
        print(json.dumps(result, indent=2))
        return
    print(f"variant {args.variant}: {json.dumps(variant_fields)}")
    print(table(rows))
    print(f"thesis: plant lag 11 samples (fig. 3.8); a step rings (fig. 4.4). wall {result['wall_s']:.0f} s")


if __name__ == "__main__":
    main()
