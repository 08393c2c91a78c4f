"""Identification runs: drive any :class:`Plant` with an excitation and record every reading."""

from __future__ import annotations

from pathlib import Path

from tqdm import tqdm

from tdcr.plant import Plant
from tdcr.sysid.excitation import ExcitationConfig, excitation_commands
from tdcr.sysid.recording import RecordingWriter, base_metadata


def plant_description(plant: Plant) -> dict:
    """What a recording says about the plant: its limits and, for the twin, its config."""
    config = getattr(plant, "config", None)
    description = {"class": type(plant).__name__, "limits": plant.limits.to_dict()}
    if config is not None and hasattr(config, "to_dict"):
        description["config"] = config.to_dict()
    return description


def collect_run(
    plant: Plant,
    excitation: ExcitationConfig,
    n_samples: int,
    path: Path,
    kind: str = "identification",
    force: bool = False,
    progress: bool = False,
) -> Path:
    """Reset the plant, then send one excitation command per arriving reading.

    The recording is journaled as it goes (a crash loses at most ``flush_every`` rows)
    and becomes ``path`` (Parquet) when the run ends.
    """
    if n_samples < 1:
        raise ValueError(f"n_samples must be >= 1. Got {n_samples}")
    rate = plant.limits.rate_hz
    commands = excitation_commands(excitation, n_samples, rate)
    metadata = base_metadata(
        kind,
        seed=excitation.seed,
        excitation=excitation.to_dict(),
        plant=plant_description(plant),
        n_planned=n_samples,
        rate_hz=rate,
    )
    with RecordingWriter(path, metadata, force=force, flush_every=max(1, round(rate))) as writer:
        reading = plant.reset()
        for command in tqdm(
            commands, desc=f"collect {kind}", unit="sample", disable=not progress, mininterval=1.0
        ):
            sent = plant.step(command)
            writer.append(reading, sent.command_mm, sent.clipped)
            reading = sent
    return Path(path)
