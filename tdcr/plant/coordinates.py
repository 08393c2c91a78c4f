"""Normalised coordinates (thesis §3.2.2): 0..1 per tracked coordinate between the extrema
reached at ±8 mm (the tip's x, y, z; a joint sensor's too).

Results are reported in these coordinates; the environment observes and rewards in them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Workspace:
    """Bounds (mm) of each tracked coordinate that define normalised coordinates."""

    low_mm: np.ndarray
    high_mm: np.ndarray
    names: tuple[str, ...] | None = None
    """The coordinates' names (the plant's output names); None: ``y1, y2, …``."""

    def __post_init__(self) -> None:
        if np.any(np.asarray(self.high_mm) <= np.asarray(self.low_mm)):
            raise ValueError(f"workspace bounds must have high > low. Got {self.low_mm} .. {self.high_mm}")
        if self.names is None:
            object.__setattr__(self, "names", tuple(f"y{i + 1}" for i in range(np.size(self.low_mm))))
        if len(self.names) != np.size(self.low_mm):
            raise ValueError(f"workspace names {self.names} do not match its {np.size(self.low_mm)} bounds")

    @classmethod
    def from_dict(cls, workspace_mm: dict[str, list[float]]) -> Workspace:
        """From ``{"x": [min, max], "y": ..., ...}`` (every tracked coordinate, in the plant's
        output order) as in ``PlantLimits.workspace_mm``."""
        try:
            bounds = np.array([workspace_mm[name] for name in workspace_mm], dtype=float)
            if bounds.ndim != 2 or bounds.shape[1] != 2:
                raise ValueError("each bound must be [min, max]")
        except (KeyError, TypeError, ValueError) as error:
            raise ValueError(
                f"workspace must map each coordinate to [min, max]. Got {workspace_mm!r}"
            ) from error
        return cls(bounds[:, 0], bounds[:, 1], tuple(workspace_mm))

    def to_dict(self) -> dict[str, list[float]]:
        """``{"x": [min, max], ...}``, the inverse of :meth:`from_dict`."""
        return {name: [float(self.low_mm[i]), float(self.high_mm[i])] for i, name in enumerate(self.names)}

    @property
    def span_mm(self) -> np.ndarray:
        return self.high_mm - self.low_mm

    @property
    def bounds_mm(self) -> np.ndarray:
        """(n_outputs, 2) rows of (min, max)."""
        return np.column_stack([self.low_mm, self.high_mm])

    def normalise(self, position_mm: np.ndarray) -> np.ndarray:
        return (np.asarray(position_mm) - self.low_mm) / self.span_mm

    def to_mm(self, normalised: np.ndarray) -> np.ndarray:
        return self.low_mm + np.asarray(normalised) * self.span_mm
