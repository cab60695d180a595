"""Matplotlib helpers shared by the evaluations: every figure is saved as PNG and SVG.

Figures are :class:`matplotlib.figure.Figure` objects drawn on their own Agg canvas, never
pyplot's: importing this module does not touch the global backend (a user's interactive
session keeps its own), and no figure is registered anywhere, so nothing leaks.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from toolkit.io.atomic import atomic_path


def new_figure(width: float = 6.4, height: float = 4.4, layout: str | None = "constrained"):
    """A figure not registered with pyplot's global state (no leaks across many saves).
    `layout` None: fixed margins (no layout solver at every save)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=120, layout=layout)
    FigureCanvasAgg(fig)  # its own canvas: savefig never needs pyplot's backend
    return fig


def save_figure(fig, outdir: str | os.PathLike, stem: str) -> list[Path]:
    """Write ``stem.png`` and ``stem.svg`` atomically into `outdir`; returns the two paths."""
    out = []
    for ext in ("png", "svg"):
        path = Path(outdir) / f"{stem}.{ext}"
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format=ext)
        out.append(path)
    return out


def histogram_figure(values: np.ndarray, xlabel: str, title: str, bins: int = 100,
                     value_range: tuple[float, float] | None = None, marks: tuple[float, ...] = ()):
    """Fig. 12/18-like histogram of distances with optional vertical marks (e.g. 10 cm).

    Drawn as one filled step outline over NumPy's bin counts (``Axes.stairs``), with fixed
    margins: the same picture as ``Axes.hist``'s bars without one patch per bin and without
    the layout solver, which made drawing and saving the PNG and SVG ~2x slower (issue 20)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    fig = new_figure(layout=None)
    fig.subplots_adjust(left=0.13, right=0.97, bottom=0.12, top=0.92)
    ax = fig.add_subplot()
    if v.size:
        counts, edges = np.histogram(v, bins=bins, range=value_range)
        ax.stairs(counts, edges, fill=True, color="#3a7dc9")
        ax.set_ylim(0, max(int(counts.max()), 1) * 1.05)
    for m in marks:
        ax.axvline(m, color="#c0392b", lw=1, ls="--")
        ax.text(m, ax.get_ylim()[1] * 0.95, f" {m * 100:g} cm", color="#c0392b", va="top", fontsize=8)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("points")
    ax.set_title(title, fontsize=10)
    return fig


def preload() -> None:
    """Import matplotlib's Figure and Agg canvas in a background thread, so that a command
    computing for seconds first (C2C) finds them loaded when it draws: the import (~0.5 CPU s,
    mostly Python) then runs beside the computation's GIL-free kernels instead of after them.
    A later import waits for this one to finish (Python's import lock), never sees half a module."""
    import threading

    def load() -> None:
        import matplotlib.backends.backend_agg  # noqa: F401
        import matplotlib.figure  # noqa: F401

    threading.Thread(target=load, name="matplotlib-preload", daemon=True).start()


def close(fig) -> None:
    """Release a figure made by :func:`new_figure` (no pyplot state to clear: the tree makes none)."""
    fig.clear()
