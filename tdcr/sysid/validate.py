"""Validation of a NARX model on a physically separate run (thesis §3.3.6, figs. 4.3, 4.4, B.1)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tdcr.errors import TdcrError
from tdcr.plant import Channels
from tdcr.plant.config import TRACKER_RATE_HZ
from tdcr.plant.step_response import StepResponse
from tdcr.sysid.narx import NarxModel
from tdcr.sysid.recording import Recording


def _require_known(recording: Recording, what: str) -> None:
    if not np.all(np.isfinite(recording.positions_mm)):
        raise TdcrError(f"the {what} run has invalid samples; repair it first (`tdcr sysid repair`)")


def require_same_channels(model: NarxModel, recording: Recording, what: str) -> None:
    """Refuse a run whose commands or outputs are not the model's (by name, hence width)."""
    ours, theirs = model.channels, recording.channels
    for kind in ("command_names", "output_names"):
        if getattr(ours, kind) != getattr(theirs, kind):
            label = kind.split("_")[0]
            raise TdcrError(
                f"the {what} run's {label}s are {list(getattr(theirs, kind))} but the model's are "
                f"{list(getattr(ours, kind))}: use a run of the system the model was identified on"
            )


@dataclass
class Validation:
    """Free-run and one-step predictions of a run, against what was measured."""

    time_s: np.ndarray
    measured_mm: np.ndarray
    predicted_mm: np.ndarray
    """Free run, seeded with the first ``seeds`` measured samples."""
    one_step_mm: np.ndarray
    seeds: int
    range_mm: np.ndarray
    """Each coordinate's range in the model's normalisation (extrema of the training run)."""
    repaired: np.ndarray
    channels: Channels
    """The model's channels: the outputs name the metrics' keys and the plots' axes."""

    @property
    def errors_mm(self) -> np.ndarray:
        return (self.predicted_mm - self.measured_mm)[self.seeds :]

    def metrics(self) -> dict:
        """Per output (keyed by its name; values in its unit, ``units`` says which: the keys'
        ``_mm`` is the endoscope's unit, kept so that summaries compare across versions)."""
        errors = self.errors_mm
        one_step = self.one_step_mm - self.measured_mm[self.seeds :]
        max_error = np.abs(errors).max(axis=0)
        names = self.channels.output_names

        def per_output(values: np.ndarray) -> dict[str, float]:
            return dict(zip(names, values.tolist(), strict=True))

        return {
            "free_run_rmse_mm": per_output(np.sqrt(np.mean(errors**2, axis=0))),
            "free_run_max_error_mm": per_output(max_error),
            "free_run_max_error_percent_of_range": per_output(100 * max_error / self.range_mm),
            "free_run_mean_error_mm": per_output(errors.mean(axis=0)),
            "one_step_rmse_mm": per_output(np.sqrt(np.mean(one_step**2, axis=0))),
            "units": {c.name: c.unit for c in self.channels.outputs},
            "samples": len(errors),
            "thesis_max_error_percent_of_range": 20.0,
        }


def validate(model: NarxModel, recording: Recording) -> Validation:
    """Predict the whole run from its commands (free run) and one step ahead."""
    _require_known(recording, "validation")
    require_same_channels(model, recording, "validation")
    seeds = model.structure.max_delay
    if len(recording) <= seeds:
        raise TdcrError(
            f"the validation run has {len(recording)} samples; the model's delays need more than {seeds}"
        )
    predicted = model.free_run_mm(recording.commands_mm, recording.positions_mm[:seeds])
    one_step = model.one_step_mm(recording.commands_mm, recording.positions_mm)
    return Validation(
        recording.time_s - recording.time_s[0],
        recording.positions_mm,
        predicted,
        one_step,
        seeds,
        model.normaliser.y_range_mm,
        recording.repaired,
        model.channels,
    )


@dataclass
class StepComparison:
    """Plant and model step responses on the same command sequence."""

    plant: StepResponse
    model: StepResponse
    channels: Channels
    """The model's channels (the response is read on the first output)."""

    def metrics(self) -> dict:
        plant, model = self.plant.metrics(), self.model.metrics()
        return {
            "plant": plant,
            "model": model,
            "overshoot_error_percent_points": model["overshoot_percent"] - plant["overshoot_percent"],
            "rmse_mm": float(np.sqrt(np.mean((self.model.positions_mm - self.plant.positions_mm) ** 2))),
        }


def step_comparison(model: NarxModel, step_run: Recording) -> StepComparison:
    """Free-run the model through a recorded step run (excitation kind ``step``)."""
    _require_known(step_run, "step")
    require_same_channels(model, step_run, "step")
    excitation = step_run.metadata.get("excitation", {})
    if excitation.get("kind") != "step":
        raise TdcrError("the step run must be recorded with the 'step' excitation")
    seeds = model.structure.max_delay
    times = step_run.time_s - step_run.time_s[0]
    predicted = model.free_run_mm(step_run.commands_mm, step_run.positions_mm[:seeds])
    step_mm, step_time = float(excitation["amplitude_mm"]), float(excitation["step_time_s"])
    # The command row t produces reading t + 1: the response to a step sent at t0 starts at t0 + 1 sample.
    step_time += 1.0 / step_run.metadata.get("rate_hz", TRACKER_RATE_HZ)
    return StepComparison(
        StepResponse(times, step_run.positions_mm, step_mm, step_time),
        StepResponse(times, predicted, step_mm, step_time),
        model.channels,
    )
