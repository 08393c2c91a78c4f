"""Matplotlib set-up shared by every stage: headless (Agg) figures saved atomically."""

from __future__ import annotations

import io
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.figure import Figure

from tdcr.io import write_bytes_atomic


def new_figure(
    n_rows: int = 1, n_cols: int = 1, width_in: float = 6.4, height_in: float = 4.0, squeeze: bool = True
):
    """A figure and its axes (squeezed like ``plt.subplots`` unless ``squeeze`` is False: then
    always a 2-D array, for a panel per channel of any number) with a constrained layout."""
    return plt.subplots(n_rows, n_cols, figsize=(width_in, height_in), layout="constrained", squeeze=squeeze)


def save_figure(figure: Figure, path: Path, dpi: int = 120) -> Path:
    """Write ``figure`` as PNG to ``path`` atomically and close it."""
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=dpi)
    plt.close(figure)
    write_bytes_atomic(Path(path), buffer.getvalue())
    return Path(path)
