"""Identification runs: drive any :class:`Plant` with an excitation and record every reading."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from tqdm import tqdm

from tdcr.io import json_differences
from tdcr.plant import Plant
from tdcr.plant.safety import SafePlant, safe_plant
from tdcr.sysid.excitation import ExcitationConfig, excitation_commands
from tdcr.sysid.recording import (
    Recording,
    RecordingError,
    RecordingWriter,
    base_metadata,
    read_recording,
    unfinished,
)


def plant_description(plant: SafePlant) -> dict:
    """What a recording says about the plant: its limits, the safety layer's config and, for
    the twin, its config."""
    inner = plant.plant
    config = getattr(inner, "config", None)
    description = {
        "class": type(inner).__name__,
        "limits": plant.limits.to_dict(),
        "safety": plant.description(),
    }
    if config is not None and hasattr(config, "to_dict"):
        description["config"] = config.to_dict()
    return description


RESUME_CHECKED = ("kind", "excitation", "n_planned", "rate_hz", "plant")
"""Metadata a resumed run must share with the run it continues."""


def check_resumable(earlier: Recording, metadata: dict[str, Any], path: Path) -> None:
    """Refuse to continue ``earlier`` with a run described by another ``metadata``."""
    planned = json.loads(json.dumps(metadata))
    for key in RESUME_CHECKED:
        differences = json_differences(earlier.metadata.get(key), planned[key], key)
        if differences:
            raise RecordingError(
                f"{path}: cannot resume: this run differs from the recorded one in "
                f"{differences[0]}; repeat the original options, or pass --force to record it afresh"
            )
    if len(earlier) > planned["n_planned"]:
        raise RecordingError(
            f"{path}: holds {len(earlier)} rows, more than the {planned['n_planned']} planned"
        )


def collect_run(
    plant: Plant,
    excitation: ExcitationConfig,
    n_samples: int,
    path: Path,
    kind: str = "identification",
    force: bool = False,
    progress: bool = False,
    resume: bool = False,
) -> Path:
    """Reset the plant, then send one excitation command per arriving reading.

    The plant is driven through the safety layer (:func:`safe_plant`; its config goes in
    the metadata). The recording is journaled as it goes (a crash loses at most
    ``flush_every`` rows) and becomes ``path`` (Parquet) when the run ends. A safe stop
    ends the run with :class:`~tdcr.plant.safety.SafeStopError`: the rows before it are
    kept as an unfinished recording, which ``resume`` continues from a tension reset.

    ``resume``: continue an unfinished run at ``path`` (see :func:`unfinished`) instead of
    refusing it; a finished one is left as it is, and with nothing there the run starts
    afresh. A plant cannot be rewound, so the resumed part starts from a tension reset with
    excitation sample ``k`` (the first one not recorded; the signal is regenerated from its
    seed, so it is the same one); ``k`` is appended to the metadata's ``resumed_at``.
    Row ``k`` holds the reset's reading, so its position does not follow from row
    ``k - 1``'s command, and the plant clock may jump: treat ``resumed_at`` as gaps.
    """
    if n_samples < 1:
        raise ValueError(f"n_samples must be >= 1. Got {n_samples}")
    plant = safe_plant(plant)
    rate = plant.limits.rate_hz
    commands = excitation_commands(excitation, n_samples, rate, n_commands=plant.limits.channels.n_commands)
    metadata = base_metadata(
        kind,
        plant.limits.channels,
        seed=excitation.seed,
        excitation=excitation.to_dict(),
        plant=plant_description(plant),
        n_planned=n_samples,
        rate_hz=rate,
    )
    earlier = unfinished(path) if resume else None
    if resume and earlier is None and Path(path).exists():  # finished: kept if it is this run
        check_resumable(read_recording(path), metadata, Path(path))
        return Path(path)
    start = 0
    if earlier is not None:
        check_resumable(earlier, metadata, Path(path))
        start = len(earlier)
        seams = list(earlier.metadata.get("resumed_at", []))
        metadata["resumed_at"] = [*seams, start] if 0 < start < n_samples else seams
    with RecordingWriter(
        path, metadata, force=force, flush_every=max(1, round(rate)), earlier=earlier
    ) as writer:
        if start == n_samples:
            return Path(path)
        reading = plant.reset()
        for command in tqdm(
            commands[start:],
            desc=f"collect {kind}",
            unit="sample",
            disable=not progress,
            mininterval=1.0,
            initial=start,
            total=n_samples,
        ):
            stops = plant.stops
            sent = plant.step(command)
            answer = sent if plant.last_stop is None else plant.last_stop.reading  # not the reset's
            writer.append(reading, answer.command_mm, answer.clipped)
            plant.refuse_stops_since(stops, f"{path}: sample {writer.count}")
            reading = sent
    return Path(path)
