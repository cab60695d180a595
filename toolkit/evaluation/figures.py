"""Matplotlib helpers shared by the evaluations: every figure is saved as PNG and SVG.

Figures are :class:`matplotlib.figure.Figure` objects drawn on their own Agg canvas, never
pyplot's: importing this module does not touch the global backend (a user's interactive
session keeps its own), and no figure is registered anywhere, so nothing leaks. The C2C
histogram is the exception: :class:`Histogram` draws it with Pillow and writes the SVG as text
(see the note above it: matplotlib's import alone was a sixth of the C2C command).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from toolkit.io.atomic import atomic_path


def new_figure(width: float = 6.4, height: float = 4.4):
    """A figure not registered with pyplot's global state (no leaks across many saves)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=120, layout="constrained")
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


# --------------------------------------------------------------------------------------- histogram
# The C2C histogram is drawn with Pillow (PNG) and written as plain SVG, not with matplotlib:
# importing matplotlib's Figure and Agg canvas costs 0.5-0.9 CPU s, drawing and saving both files
# another 0.25, together a third of a whole `evaluate c2c` command on 1 M x 5 M points (issue 20:
# the command must be 3x faster than CloudCompare's). A histogram is bars, two axes with ticks, a
# few labels: Pillow draws the PNG in ~20 ms (its own scalable font) and the SVG is text.
HIST_SIZE_PX = (768, 528)  # 6.4 x 4.4 in at 120 dpi, the other figures' size
_HIST_BOX = (92, 40, 748, 458)  # the plot area: left, top, right, bottom (pixels)
_BAR, _MARK, _INK = "#3a7dc9", "#c0392b", "#222222"


def nice_ticks(lo: float, hi: float, target: int = 6) -> np.ndarray:
    """Round tick values (1, 2, 2.5 or 5 times a power of ten) covering [lo, hi], about `target` of them."""
    if not (np.isfinite(lo) and np.isfinite(hi)) or hi <= lo:
        return np.array([lo])
    raw = (hi - lo) / max(target - 1, 1)
    mag = 10.0 ** np.floor(np.log10(raw))
    step = mag * next(m for m in (1.0, 2.0, 2.5, 5.0, 10.0) if m * mag >= raw * (1 - 1e-9))
    first = np.ceil(lo / step - 1e-9) * step
    ticks = np.arange(first, hi + step * 1e-6, step)
    return np.round(ticks / step) * step + 0.0  # no 0.30000000000000004, no -0


def _tick_text(v: float) -> str:
    return f"{v:,.0f}" if abs(v) >= 1000 else f"{v:g}"


@dataclass
class Histogram:
    """Bin counts over `edges` with an x label, a title and dashed vertical `marks` (value, label)."""

    counts: np.ndarray
    edges: np.ndarray
    xlabel: str
    title: str
    marks: tuple[tuple[float, str], ...] = ()

    def _geometry(self):
        x0, y0, x1, y1 = _HIST_BOX
        lo, hi = float(self.edges[0]), float(self.edges[-1])
        top = max(float(self.counts.max()) if self.counts.size else 0.0, 1.0) * 1.05
        def sx(v):
            return x0 + (np.asarray(v, dtype=float) - lo) / (hi - lo) * (x1 - x0)
        def sy(c):
            return y1 - np.asarray(c, dtype=float) / top * (y1 - y0)
        xt = [t for t in nice_ticks(lo, hi) if lo - 1e-12 <= t <= hi + 1e-12]
        yt = [t for t in nice_ticks(0.0, top) if t <= top]
        return sx, sy, xt, yt

    def write_png(self, path: str | os.PathLike) -> None:
        """The histogram as a PNG of :data:`HIST_SIZE_PX` (Pillow)."""
        from PIL import Image, ImageDraw, ImageFont

        x0, y0, x1, y1 = _HIST_BOX
        sx, sy, xt, yt = self._geometry()
        img = Image.new("RGB", HIST_SIZE_PX, "white")
        dr = ImageDraw.Draw(img)
        font, small, title_font = (ImageFont.load_default(size=s) for s in (14, 11, 14))
        xs, ys = sx(self.edges), sy(self.counts)
        for i in range(len(self.counts)):
            if self.counts[i] > 0:
                dr.rectangle([xs[i], ys[i], max(xs[i + 1] - 1, xs[i]), y1], fill=_BAR)
        for t in xt:
            x = float(sx(t))
            dr.line([x, y1, x, y1 + 5], fill=_INK)
            dr.text((x, y1 + 8), _tick_text(t), fill=_INK, font=font, anchor="mt")
        for t in yt:
            y = float(sy(t))
            dr.line([x0 - 5, y, x0, y], fill=_INK)
            dr.text((x0 - 8, y), _tick_text(t), fill=_INK, font=font, anchor="rm")
        for v, label in self.marks:
            x = float(sx(v))
            for ya in range(y0, y1, 8):  # dashed
                dr.line([x, ya, x, min(ya + 4, y1)], fill=_MARK)
            dr.text((x + 3, y0 + 4), label, fill=_MARK, font=small, anchor="lt")
        dr.rectangle([x0, y0, x1, y1], outline=_INK)
        dr.text(((x0 + x1) / 2, y1 + 32), self.xlabel, fill=_INK, font=font, anchor="mt")
        dr.text(((x0 + x1) / 2, y0 - 12), self.title, fill=_INK, font=title_font, anchor="mb")
        lab = Image.new("RGB", (200, 20), "white")
        ImageDraw.Draw(lab).text((100, 10), "points", fill=_INK, font=font, anchor="mm")
        img.paste(lab.rotate(90, expand=True), (6, int((y0 + y1) / 2) - 100))
        with atomic_path(Path(path)) as tmp:
            img.save(tmp, format="PNG")

    def write_svg(self, path: str | os.PathLike) -> None:
        """The same histogram as an SVG (text; one path for the bars)."""
        from xml.sax.saxutils import escape

        x0, y0, x1, y1 = _HIST_BOX
        sx, sy, xt, yt = self._geometry()
        xs, ys = sx(self.edges), sy(self.counts)
        bars = "".join(f"M{xs[i]:.2f} {y1}V{ys[i]:.2f}H{xs[i + 1]:.2f}V{y1}Z"
                       for i in range(len(self.counts)) if self.counts[i] > 0)
        w, h = HIST_SIZE_PX
        out = ['<?xml version="1.0" encoding="utf-8"?>',
               f'<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" '
               'font-family="DejaVu Sans, Arial, sans-serif" font-size="14">',
               f'<rect width="{w}" height="{h}" fill="white"/>',
               f'<path d="{bars}" fill="{_BAR}"/>']
        for t in xt:
            x = float(sx(t))
            out.append(f'<line x1="{x:.2f}" y1="{y1}" x2="{x:.2f}" y2="{y1 + 5}" stroke="{_INK}"/>'
                       f'<text x="{x:.2f}" y="{y1 + 22}" text-anchor="middle">{escape(_tick_text(t))}</text>')
        for t in yt:
            y = float(sy(t))
            out.append(f'<line x1="{x0 - 5}" y1="{y:.2f}" x2="{x0}" y2="{y:.2f}" stroke="{_INK}"/>'
                       f'<text x="{x0 - 8}" y="{y + 5:.2f}" text-anchor="end">{escape(_tick_text(t))}</text>')
        for v, label in self.marks:
            x = float(sx(v))
            out.append(f'<line x1="{x:.2f}" y1="{y0}" x2="{x:.2f}" y2="{y1}" stroke="{_MARK}" stroke-dasharray="4 4"/>'
                       f'<text x="{x + 3:.2f}" y="{y0 + 14}" fill="{_MARK}" font-size="11">{escape(label)}</text>')
        out += [f'<rect x="{x0}" y="{y0}" width="{x1 - x0}" height="{y1 - y0}" fill="none" stroke="{_INK}"/>',
                f'<text x="{(x0 + x1) / 2}" y="{y1 + 46}" text-anchor="middle">{escape(self.xlabel)}</text>',
                f'<text x="{(x0 + x1) / 2}" y="{y0 - 12}" text-anchor="middle">{escape(self.title)}</text>',
                f'<text transform="translate(20 {(y0 + y1) / 2}) rotate(-90)" text-anchor="middle">points</text>',
                "</svg>"]
        with atomic_path(Path(path)) as tmp:
            Path(tmp).write_text("\n".join(out) + "\n", encoding="utf-8")

    def save(self, outdir: str | os.PathLike, stem: str) -> list[Path]:
        """Write ``stem.png`` and ``stem.svg`` into `outdir` (atomically); returns the two paths."""
        png, svg = Path(outdir) / f"{stem}.png", Path(outdir) / f"{stem}.svg"
        self.write_png(png)
        self.write_svg(svg)
        return [png, svg]


def histogram(values: np.ndarray, xlabel: str, title: str, bins: int = 100,
              value_range: tuple[float, float] | None = None, marks: tuple[float, ...] = ()) -> Histogram:
    """Fig. 12/18-like histogram of the finite `values` with dashed marks (metres, labelled in cm)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if value_range is None:
        value_range = (float(v.min()), float(v.max())) if v.size else (0.0, 1.0)
        if value_range[1] <= value_range[0]:
            value_range = (value_range[0] - 0.5, value_range[0] + 0.5)
    counts, edges = np.histogram(v, bins=bins, range=value_range)
    return Histogram(counts, edges, xlabel, title, tuple((float(m), f"{m * 100:g} cm") for m in marks))


def close(fig) -> None:
    """Release a figure made by :func:`new_figure` (no pyplot state to clear: the tree makes none)."""
    fig.clear()
