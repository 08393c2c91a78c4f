"""The twin replaying a recorded run: its readings under the run's commands, noise-free.

What a calibration compares with the recording (:mod:`tdcr.sysid.calibration`), and the
configs it tries (:func:`with_parameters`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from tdcr.plant.config import TrackerConfig, TwinConfig
from tdcr.plant.interface import PlantDivergenceError
from tdcr.plant.twin import MujocoTwin


def quiet(config: TwinConfig) -> TwinConfig:
    """``config`` with a noise-free tracker that never drops a sample: the twin's prediction."""
    silent = TrackerConfig(
        position_noise_mm=0.0, dropout_max_probability=0.0, dropout_edge_probability=0.0, tension_noise_n=0.0
    )
    return dataclasses.replace(config, tracker=silent)


def simulate(config: TwinConfig, commands_mm: np.ndarray, restarts: Sequence[int] = ()):
    """The twin's positions and tensions at every row of a run of ``commands_mm``: (T, n_y),
    (T, n_t). ``None`` if the simulation diverged."""
    twin = MujocoTwin(quiet(config))
    positions = np.empty((len(commands_mm), twin.channels.n_outputs))
    tensions = np.empty((len(commands_mm), twin.channels.n_tendons))
    try:
        reading = twin.reset()
        for row, command in enumerate(commands_mm):
            if row in restarts:
                reading = twin.reset()
            positions[row], tensions[row] = reading.position_mm, reading.tendon_tension_n
            reading = twin.step(command)
    except PlantDivergenceError:
        return None
    return positions, tensions


def simulate_job(job: dict):
    """:func:`simulate` of a picklable job (config as a dict), for worker processes."""
    return simulate(TwinConfig.from_dict(job["config"]), job["commands_mm"], job["restarts"])


def with_parameters(start: TwinConfig, values: dict[str, float]) -> TwinConfig:
    """``start`` with some fields replaced; a new Young's modulus scales every section's own
    modulus by the same ratio (the tube's material changed, not one section)."""
    config = dataclasses.replace(start, **values)
    if "youngs_modulus_pa" in values and start.sections:
        ratio = values["youngs_modulus_pa"] / start.youngs_modulus_pa
        sections = tuple(
            s
            if s.youngs_modulus_pa is None
            else dataclasses.replace(s, youngs_modulus_pa=s.youngs_modulus_pa * ratio)
            for s in start.sections
        )
        config = dataclasses.replace(config, sections=sections)
    return config
