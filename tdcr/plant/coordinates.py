"""Normalised coordinates (thesis §3.2.2): 0..1 per axis between the extrema reached at ±8 mm.

Results are reported in these coordinates; the environment observes and rewards in them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Workspace:
    """Per-axis bounds of the tip position (mm) that define normalised coordinates."""

    low_mm: np.ndarray
    high_mm: np.ndarray

    def __post_init__(self) -> None:
        if np.any(np.asarray(self.high_mm) <= np.asarray(self.low_mm)):
            raise ValueError(f"workspace bounds must have high > low. Got {self.low_mm} .. {self.high_mm}")

    @classmethod
    def from_dict(cls, workspace_mm: dict[str, list[float]]) -> Workspace:
        """From ``{"x": [min, max], "y": ..., "z": ...}`` as in ``PlantLimits.workspace_mm``."""
        try:
            bounds = np.array([workspace_mm[axis] for axis in "xyz"], dtype=float)
        except (KeyError, TypeError) as error:
            raise ValueError(f"workspace must map x, y, z to [min, max]. Got {workspace_mm!r}") from error
        return cls(bounds[:, 0], bounds[:, 1])

    def to_dict(self) -> dict[str, list[float]]:
        """``{"x": [min, max], ...}``, the inverse of :meth:`from_dict`."""
        return {axis: [float(self.low_mm[i]), float(self.high_mm[i])] for i, axis in enumerate("xyz")}

    @property
    def span_mm(self) -> np.ndarray:
        return self.high_mm - self.low_mm

    @property
    def bounds_mm(self) -> np.ndarray:
        """(3, 2) rows of (min, max)."""
        return np.column_stack([self.low_mm, self.high_mm])

    def normalise(self, position_mm: np.ndarray) -> np.ndarray:
        return (np.asarray(position_mm) - self.low_mm) / self.span_mm

    def to_mm(self, normalised: np.ndarray) -> np.ndarray:
        return self.low_mm + np.asarray(normalised) * self.span_mm
