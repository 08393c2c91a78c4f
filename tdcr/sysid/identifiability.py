"""Identifiability checks of the calibration: twins drawn around a config, and how close a
calibration came to the twin it was calibrated on (the suite's short case,
``benchmarks/calibration.py``'s drawn twins, the pipeline's self-check)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from tdcr.plant.config import TwinConfig
from tdcr.sysid.replay import with_parameters

DRAW_FACTORS = {
    "transport_delay_s": (0.6, 1.4),
    "motor_timeconst_s": (0.6, 1.5),
    "youngs_modulus_pa": (0.75, 1.25),
    "damping_time_s": (0.6, 1.6),
    "tip_mass_kg": (0.6, 1.6),
    "tendon_friction_n": (0.5, 1.5),
    "pretension_n": (0.7, 1.5),
}
"""Ranges, as factors of the starting value, that a check's twins draw their parameters from
(log-uniformly): the spread of a bench's unknowns around the defaults."""
TOLERANCES = {
    "transport_delay_s": ("samples", 1.0),
    "motor_timeconst_s": ("relative", 0.20),
    "youngs_modulus_pa": ("relative", 0.05),
    "damping_time_s": ("relative", 0.20),
    "tip_mass_kg": ("relative", 0.10),
    "tendon_friction_n": ("relative", 0.25),
    "pretension_n": ("relative", 0.10),
}
"""How close a calibration must recover each parameter: the delay within one control sample,
the others within a fraction of the true value (issue 24's; motor lag and pretension ours)."""


def drawn_twin(start: TwinConfig, rng: np.random.Generator) -> TwinConfig:
    """A twin whose :data:`DRAW_FACTORS` parameters are drawn around ``start``'s."""
    values = {
        name: getattr(start, name) * math.exp(rng.uniform(math.log(low), math.log(high)))
        for name, (low, high) in DRAW_FACTORS.items()
    }
    return with_parameters(start, values)


def recovery(truth: TwinConfig, estimate: TwinConfig, names: Sequence[str]) -> dict[str, dict]:
    """Per parameter: the error (in samples for the delay, else relative), the tolerance of
    :data:`TOLERANCES` and whether it is met."""
    table = {}
    for name in names:
        kind, tolerance = TOLERANCES[name]
        true, found = getattr(truth, name), getattr(estimate, name)
        error = (found - true) * truth.control_rate_hz if kind == "samples" else found / true - 1
        table[name] = {"error": error, "unit": kind, "tolerance": tolerance, "met": abs(error) <= tolerance}
    return table
