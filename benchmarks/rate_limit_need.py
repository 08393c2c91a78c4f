"""What rate limit (largest command change per tracker period, mm) the pipeline's commands need.

Measures the largest per-step change of a pair's command in the thesis's identification
excitation (random square wave, 36,000 samples) and the multisine alternative, and in
model-based expert trajectories (``--pairs`` ordered pairs of the 3×3 grid on a NARX model,
the step from the start point's command included). A safety rate limit below these numbers
changes the identification data or the experts' inputs (thesis §3.3.1, §3.4). SAC's own
actions (uniform before ``learning_starts``, tanh-squashed after) can change by the full
±8 mm range from one step to the next by construction.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/rate_limit_need.py --model runs/sysid/model.npz
"""

from __future__ import annotations

from pathlib import Path

import click
import numpy as np

from tdcr.clitools import emit
from tdcr.experts.trajectories import ExpertConfig, generate_experts
from tdcr.sysid.excitation import ExcitationConfig, excitation_commands
from tdcr.sysid.narx import NarxModel


def max_step_mm(commands_mm: np.ndarray) -> float:
    """Largest |Δu| of either pair between consecutive rows (the last axis is the pair)."""
    return float(np.abs(np.diff(commands_mm, axis=-2)).max())


def quantile_step_mm(commands_mm: np.ndarray, q: float) -> float:
    return float(np.quantile(np.abs(np.diff(commands_mm, axis=-2)), q))


@click.command()
@click.option("--model", "model_path", type=click.Path(exists=True, path_type=Path), required=True)
@click.option("--pairs", default=9, help="Ordered point pairs of the expert grid optimised (of 81).")
@click.option("--max-iterations", default=30)
def main(model_path: Path, pairs: int, max_iterations: int) -> None:
    square = excitation_commands(ExcitationConfig(kind="square"), 36_000, n_commands=2)
    multisine = excitation_commands(ExcitationConfig(kind="multisine"), 36_000, n_commands=2)
    model = NarxModel.load(model_path)
    rng = np.random.default_rng(0)
    chosen = [tuple(map(int, p)) for p in rng.choice(9, size=(pairs, 2))]
    experts = generate_experts(model, ExpertConfig(max_iterations=max_iterations, per_pair=1), chosen)
    # An expert starts from its start point's command: include that jump too.
    starts = experts.points_commands_mm[experts.start][:, None, :]
    expert_inputs = np.concatenate([starts, experts.inputs_mm], axis=1)
    emit(
        {
            "square_wave_max_step_mm": max_step_mm(square),
            "square_wave_p99_step_mm": quantile_step_mm(square, 0.99),
            "multisine_max_step_mm": max_step_mm(multisine),
            "experts_max_step_mm": max_step_mm(expert_inputs),
            "experts_p90_step_mm": quantile_step_mm(expert_inputs, 0.9),
            "experts_p50_step_mm": quantile_step_mm(expert_inputs, 0.5),
            "expert_pairs": len(chosen),
        },
        True,
    )


if __name__ == "__main__":
    main()
