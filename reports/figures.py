"""Matplotlib figures for the report, saved atomically as PNG; blank-figure check.

Figures are :class:`matplotlib.figure.Figure` objects on their own Agg canvas (no pyplot, no
global backend change at import), so building many reports in one process leaks nothing.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from toolkit.io.atomic import atomic_path

BLUE = "#3a7dc9"
RED = "#c0392b"
GREY = "#7f8c8d"


def new_figure(width: float = 6.4, height: float = 3.8, ncols: int = 1, nrows: int = 1, **subplot_kw):
    """A constrained-layout figure and its axes (an array when there is more than one)."""
    fig = Figure(figsize=(width, height), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=True, **subplot_kw)
    return fig, axes


def save_png(fig, path: str | os.PathLike) -> Path:
    """Write `fig` as PNG atomically; returns the path."""
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    return path


def image_variance(path: str | os.PathLike) -> float:
    """Pixel variance of an image (all channels, 0–1 scale); 0 for a blank image."""
    import matplotlib.image as mpimg

    img = np.asarray(mpimg.imread(str(path)), dtype=float)
    if img.dtype.kind in "ui" or img.max() > 1.0:
        img = img / 255.0
    if img.ndim == 3 and img.shape[2] == 4:
        img = img[..., :3]
    return float(img.var())


def is_blank(path: str | os.PathLike, min_variance: float = 1e-4) -> bool:
    """True when an image is (nearly) one colour."""
    return image_variance(path) < min_variance


def histogram(values: np.ndarray, path: str | os.PathLike, xlabel: str, title: str, bins: int = 100,
              value_range: tuple[float, float] | None = None, marks: tuple[float, ...] = (),
              scale: float = 1.0, unit: str = "m", mark_labels: tuple[str, ...] = ()) -> Path:
    """Histogram of finite `values` × `scale` with dashed vertical marks (in the same units),
    labelled by `mark_labels` (default: the value and unit)."""
    v = np.asarray(values, dtype=float).ravel()
    v = v[np.isfinite(v)] * scale
    fig, ax = new_figure()
    if v.size:
        ax.hist(v, bins=bins, range=value_range, color=BLUE, edgecolor="none")
    lo, hi = value_range if value_range is not None else ((float(v.min()), float(v.max())) if v.size else (0, 1))
    for i, m in enumerate(marks):
        ax.axvline(m, color=RED, lw=1, ls="--")
        text = mark_labels[i] if i < len(mark_labels) else f"{m:g} {unit}"
        right = m > lo + 0.6 * (hi - lo)  # labels near the right edge read leftwards, inside the axes
        ax.annotate(f"{text} " if right else f" {text}", (m, 0.97 - 0.06 * i), xycoords=("data", "axes fraction"),
                    va="top", ha="right" if right else "left", color=RED, fontsize=8)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("points")
    ax.set_title(title, fontsize=10)
    return save_png(fig, path)
