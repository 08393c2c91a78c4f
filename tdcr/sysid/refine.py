"""A model refined on new data: the closed-loop run of a robot that changed after it was
identified (adaptive MPC, :mod:`tdcr.control.adaptive`).

The refit is a maximum a posteriori step away from the model it starts from: Levenberg–
Marquardt on the one-step (series-parallel) errors of the new run, with a Gaussian prior
centred on the model's own weights,

    min ½‖e(θ)‖² + ½·λ‖θ − θ₀‖²,   steps (JᵀJ + (λ + μ)I) δ = −(Jᵀe + λ(θ − θ₀)),

in the model's normalisation, so the refined model keeps its workspace and a controller built
on it can take it in place of the old one. A run near one pose excites little; the prior keeps
what the new data do not determine where it was (λ = 0 is plain LM from θ₀). The guard
(:func:`held_out_rmse`) compares two models on samples the refit did not see.
"""

from __future__ import annotations

import numpy as np

from tdcr.sysid.jacobians import SeriesParallelNormalEquations, TrainingError
from tdcr.sysid.narx import NarxModel
from tdcr.sysid.network import NarxWeights, regressor_matrix
from tdcr.sysid.train import TrainConfig, lm_step


def refine_arrays(
    model: NarxModel,
    commands_mm: np.ndarray,
    outputs_mm: np.ndarray,
    epochs: int,
    prior_weight: float,
    config: TrainConfig | None = None,
) -> NarxModel:
    """``model`` refined on a gap-free run (commands (T, n_u), outputs (T, n_y), the model's
    units; row k: reading k and the command sent after it) by ``epochs`` LM epochs with the
    prior ``prior_weight`` (λ, in the units of the normalised squared errors summed over the
    run); the metadata says how far it went."""
    commands, outputs = np.asarray(commands_mm, dtype=float), np.asarray(outputs_mm, dtype=float)
    structure = model.structure
    if len(commands) != len(outputs) or len(commands) <= 3 * structure.max_delay:
        raise TrainingError(
            f"a refit needs as many commands as outputs and more than {3 * structure.max_delay} samples. "
            f"Got {len(commands)} and {len(outputs)}"
        )
    config = config or TrainConfig()
    u, y = model.normaliser.u(commands), model.normaliser.y(outputs)
    z, target = regressor_matrix(structure, u, y), y[structure.max_delay :]
    start = model.weights.flat.copy()
    theta, mu = start.copy(), config.br_mu
    normal_equations = SeriesParallelNormalEquations(z, target, structure)
    identity = np.eye(len(theta))

    def objective_at(trial: np.ndarray) -> float:
        errors = NarxWeights.from_flat(trial, structure).forward(z) - target
        return 0.5 * float(np.sum(errors**2)) + 0.5 * prior_weight * float(np.sum((trial - start) ** 2))

    first = objective_at(theta)
    objective, done = first, 0
    for _ in range(epochs):
        _, jtj, jte = normal_equations(NarxWeights.from_flat(theta, structure))
        gradient = jte + prior_weight * (theta - start)
        accepted, mu, value = lm_step(
            theta, jtj + prior_weight * identity, -gradient, objective, objective_at, mu, config
        )
        if accepted is None:
            break
        theta, objective, done = accepted, value, done + 1
    refined = NarxModel(structure, model.normaliser, NarxWeights.from_flat(theta, structure))
    refined.metadata = {
        **model.metadata,
        "refined": {
            "samples": len(commands),
            "epochs": done,
            "prior_weight": prior_weight,
            "objective": [first, objective],
        },
    }
    return refined


def held_out_rmse(model: NarxModel, commands_mm: np.ndarray, outputs_mm: np.ndarray) -> float:
    """The model's free-run error on a run it was not fitted to (seeded by its first
    ``max_delay`` samples): RMS over outputs of each output's error divided by its range in
    the model's normalisation, so that every output counts alike."""
    seeds = model.structure.max_delay
    predicted = model.free_run_mm(commands_mm, outputs_mm)
    span = model.normaliser.y_max - model.normaliser.y_min
    errors = (predicted - outputs_mm)[seeds:] / span
    value = float(np.sqrt(np.mean(errors**2)))
    return value if np.isfinite(value) else float("inf")
