"""The tip position read straight from an NDI tracker with scikit-surgerynditracker.

``NDITracker.get_frame()`` returns ``(port_handles, time_stamps, frame_numbers, tracking,
tracking_quality)``, one entry per tool; ``tracking`` holds 4×4 matrices (translation in
mm in the last column) or, with ``use quaternions``, rows ``(qw, qx, qy, qz, x, y, z)``. A
tool the tracker reports MISSING or DISABLED comes back as NaN. Such a sample, and one
whose quality (RMS error, mm) is above the configured bound, is an invalid reading
(``None``): never a made-up position.

Install with the ``bench`` extra (``pip install -e ".[bench]"``).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from tdcr.plant.bench_config import BenchConfig, BenchTimeoutError
from tdcr.plant.config import ConfigError
from tdcr.plant.interface import PlantError


def registration_matrix(config: BenchConfig) -> np.ndarray:
    """The tracker → plant transform (4×4, mm) of ``config`` (identity if none)."""
    return np.eye(4) if config.registration is None else np.asarray(config.registration, dtype=float)


def frame_position_mm(
    frame: tuple, tool: int, registration: np.ndarray, max_error_mm: float | None = None
) -> np.ndarray | None:
    """The tip position (mm, plant frame) in one ``get_frame()`` result, or None if invalid."""
    tracking = np.asarray(frame[3][tool], dtype=float)
    quality = float(frame[4][tool])
    translation = tracking.reshape(-1)[4:7] if tracking.size == 7 else tracking[:3, 3]
    if not np.all(np.isfinite(translation)) or not np.isfinite(quality):
        return None
    if max_error_mm is not None and quality > max_error_mm:
        return None
    return (registration @ np.append(translation, 1.0))[:3]


def open_tracker(config: BenchConfig) -> Any:
    """Connect to the NDI tracker that ``config.ndi`` describes and start tracking."""
    try:
        from sksurgerynditracker.nditracker import NDITracker
    except ImportError as error:
        raise ConfigError(
            f'pose_source "ndi" needs scikit-surgerynditracker: pip install -e ".[bench]" ({error})'
        ) from error
    try:
        tracker = NDITracker(dict(config.ndi))
        tracker.start_tracking()
    except (OSError, KeyError, ValueError) as error:
        raise PlantError(f"cannot start the NDI tracker with {config.ndi}: {error}") from error
    return tracker


class NdiPoseSource:
    """Tracker samples one at a time: polls ``get_frame()`` until its frame number changes."""

    def __init__(self, tracker: Any, config: BenchConfig, poll_s: float = 0.002) -> None:
        self.tracker = tracker
        self.tool = config.ndi_tool
        self.registration = registration_matrix(config)
        self.max_error_mm = config.max_tracking_error_mm
        self.poll_s = poll_s
        self._last_frame: float | None = None

    def next_sample(self, timeout_s: float) -> tuple[float, int, np.ndarray | None]:
        """The next new tracker frame: (host time in s, frames skipped since the last, position or None).

        Frames skipped are the frame counter's increments beyond one.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            frame = self.tracker.get_frame()
            number = float(frame[2][self.tool])
            if number != self._last_frame:
                skipped = 0 if self._last_frame is None else max(0, round(number - self._last_frame) - 1)
                self._last_frame = number
                position = frame_position_mm(frame, self.tool, self.registration, self.max_error_mm)
                return float(frame[1][self.tool]), skipped, position
            if time.monotonic() > deadline:
                raise BenchTimeoutError(
                    f"the NDI tracker delivered no new frame for {timeout_s} s (frame {number:.0f}): "
                    "is it tracking, the tool plugged in and the field generator on?"
                )
            time.sleep(self.poll_s)

    def close(self) -> None:
        """Stop tracking and release the tracker."""
        self.tracker.close()
