"""Shared fixtures: small exactly-known models and plants that tests can reason about."""

from __future__ import annotations

import subprocess
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from tdcr.plant import Plant, PlantLimits, Reading, endoscope_channels
from tdcr.sysid.narx import NarxModel
from tdcr.sysid.recording import Recording, base_metadata
from tdcr.sysid.synthetic import linear_narx

CHECKPOINTED_RUN = ["--steps", "120", "--evaluations", "2", "--checkpoint-every", "100"]
"""``tdcr train`` options of a run short enough for a test that checkpoints once (step 100)."""
LOCAL_GOAL = ["--goal", "35", "-17.5", "-180"]
"""A goal the linear model reaches (mm)."""


@pytest.fixture
def linear_model() -> NarxModel:
    return linear_narx()


class ScriptedPlant(Plant):
    """A plant double: the tip follows the command instantly (x = 5·A, y = 5·B mm); invalid
    readings at chosen step indices; every command sent is recorded."""

    def __init__(self, invalid_steps: set[int] | None = None, step_seconds: float = 0.0) -> None:
        self.invalid_steps = invalid_steps or set()
        self.step_seconds = step_seconds
        self.sent: list[np.ndarray] = []
        self.steps = 0
        self.resets = 0

    @property
    def limits(self) -> PlantLimits:
        return PlantLimits(
            40.0,
            8.0,
            10.0,
            {"x": (-40.0, 40.0), "y": (-40.0, 40.0), "z": (-200.0, -190.0)},
            endoscope_channels(),
        )

    def _reading(self, command: np.ndarray, valid: bool) -> Reading:
        position = np.array([5 * command[0], 5 * command[1], -195.0]) if valid else None
        return Reading(self.steps * 0.025, position, np.zeros(4), np.full(4, 0.15), command.copy())

    def reset(self) -> Reading:
        self.resets += 1
        return self._reading(np.zeros(2), True)

    def step(self, command) -> Reading:
        import time

        if self.step_seconds:
            time.sleep(self.step_seconds)
        command = np.clip(np.asarray(command, dtype=float), -8, 8)
        self.sent.append(command)
        self.steps += 1
        return self._reading(command, self.steps not in self.invalid_steps)


class TensionPlant(ScriptedPlant):
    """A scripted plant whose tension grows with the command: 0.15 N + 0.2 N per mm of |command|."""

    def _reading(self, command: np.ndarray, valid: bool) -> Reading:
        reading = super()._reading(command, valid)
        tension = np.full(4, 0.15 + 0.2 * float(np.abs(command).max()))
        return Reading(
            reading.time_s, reading.position_mm, reading.tendon_displacement_mm, tension, command.copy()
        )


def write_recording(
    path: Path, column: str | None = None, row: int = 5, repaired_rows: range | None = None
) -> Path:
    """60 samples of a smooth run; ``column`` (time, command, tension) gets a NaN at ``row``;
    ``repaired_rows`` are marked as repaired gaps (not measured) instead of valid."""
    count = 60
    repaired = np.isin(np.arange(count), list(repaired_rows or ()))
    time_s = np.arange(count) * 0.025
    commands = 4 * np.column_stack([np.sin(4 * time_s), np.cos(3 * time_s)])
    recording = Recording(
        time_s=time_s,
        commands_mm=commands,
        displacement_mm=np.column_stack([commands, -commands[:, ::-1]]),
        tension_n=np.full((count, 4), 0.15),
        positions_mm=np.column_stack([8.75 * commands, np.full(count, -180.0)]),
        valid=~repaired,
        repaired=repaired,
        clipped=np.zeros(count, dtype=bool),
        metadata=base_metadata("identification", endoscope_channels(), complete=True),
    )
    if column is not None:
        columns = {"time": recording.time_s, "command": recording.commands_mm[:, 0]}
        columns["tension"] = recording.tension_n[:, 1]
        columns[column][row] = np.nan
    recording.write(path)
    return path


PROCESS_HANG_S = 1800.0
"""Only a hang takes this long: tests wait for events, never for a speed."""


def wait_for_event(event: Callable[[], bool], process: subprocess.Popen, poll_s: float = 0.2) -> None:
    """Wait until ``event()`` holds while ``process`` runs (e.g. a checkpoint or a journal entry
    to kill it at); fail if ``process`` ends first or after :data:`PROCESS_HANG_S` (a hang)."""
    waited = 0.0
    while not event():
        assert process.poll() is None, f"the run ended (status {process.returncode}) before the event"
        assert waited < PROCESS_HANG_S, f"no event after {PROCESS_HANG_S} s: hung"
        time.sleep(poll_s)
        waited += poll_s


def write_finished_cells(folder: Path, config, figures: Callable[[dict], dict]) -> list[dict]:
    """An identification-length study in ``folder`` whose cells are all finished: each cell's
    ``cell_spec.json`` and a ``cell.json`` with ``figures(cell)``'s MPC figures (the keys of
    :data:`tdcr.experiments.identification_length.MPC_FIGURES`, ``lag_bound_rms_mm``) and a
    stable model, as :func:`~tdcr.experiments.identification_length.run_cell` writes them."""
    from tdcr.experiments.identification_length import cell_specs
    from tdcr.experiments.length_cells import CELL_RESULT, CELL_SPEC, cell_record
    from tdcr.io import write_json_atomic

    cells = cell_specs(config, folder)
    for cell in cells:
        cell_folder = Path(cell["folder"])
        cell_folder.mkdir(parents=True)
        write_json_atomic(cell_folder / CELL_SPEC, cell_record(cell))
        narx = {"x": 1.0, "y": 2.0, "z": 2.0}
        result = {
            **{key: cell[key] for key in ("length", "excitation", "seed")},
            "narx": {
                "free_run_rmse_mm": narx,
                "free_run_max_error_percent_of_range": {"x": 5.0, "y": 10.0, "z": 8.0},
                "one_step_rmse_mm": narx,
                "diverged": False,
            },
            "mpc": {"solve_p99_ms": 5.0, "safety_interventions": 0, **figures(cell)},
        }
        write_json_atomic(cell_folder / CELL_RESULT, result)
    return cells
