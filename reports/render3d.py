"""Off-screen renders of point clouds (map views like the paper's Figs. 9–11, 14–17).

PyVista/VTK renders without a display through EGL (selected automatically when no X display
is available). Should the OpenGL stack be unusable, the same view is drawn as a matplotlib
scatter instead and the returned :class:`Render` says so — the figure is never silently
missing.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from toolkit.io.atomic import atomic_path

log = logging.getLogger(__name__)

VIEWS = ("top", "side", "iso")


@dataclass
class Layer:
    """One cloud in a render: points and either per-point scalars (colour map) or one colour."""

    xyz: np.ndarray
    scalars: np.ndarray | None = None
    color: str | None = None
    label: str = ""
    point_size: float = 2.0


@dataclass
class Render:
    path: Path
    backend: str  # "pyvista" or "matplotlib"
    n_points: int


def subsample(n: int, max_points: int, seed: int = 0) -> np.ndarray:
    """Indices of at most `max_points` of `n` points, deterministic, sorted."""
    if n <= max_points:
        return np.arange(n)
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(n, size=max_points, replace=False))


def _prepare(layers: list[Layer], max_points: int) -> list[Layer]:
    total = sum(len(ly.xyz) for ly in layers)
    out = []
    for i, ly in enumerate(layers):
        xyz = np.asarray(ly.xyz, dtype=float)
        keep = np.isfinite(xyz).all(axis=1)
        if ly.scalars is not None:
            keep &= np.isfinite(np.asarray(ly.scalars, dtype=float))
        idx = np.flatnonzero(keep)
        share = max(1, int(max_points * len(ly.xyz) / max(total, 1)))
        idx = idx[subsample(len(idx), share, seed=i)]
        sc = None if ly.scalars is None else np.asarray(ly.scalars, dtype=float)[idx]
        out.append(Layer(xyz[idx], sc, ly.color, ly.label, ly.point_size))
    return out


def _ensure_offscreen_backend() -> None:
    if not os.environ.get("DISPLAY") and "VTK_DEFAULT_OPENGL_WINDOW" not in os.environ:
        os.environ["VTK_DEFAULT_OPENGL_WINDOW"] = "vtkEGLRenderWindow"


def render_cloud(layers: list[Layer], path: str | os.PathLike, view: str = "top", title: str = "",
                 scalar_label: str = "", cmap: str = "viridis", clim: tuple[float, float] | None = None,
                 max_points: int = 400_000, window: tuple[int, int] = (1100, 750), stack: bool = False) -> Render:
    """Render `layers` into a PNG at `path` from `view` ("top", "side" or "iso").

    `stack`: each layer is drawn on top of the ones before it whatever the depth (rendered one
    by one from the same camera and composited), so e.g. the Livox map is never hidden under
    the VLP-16's points (paper Figs. 9/10 draw it on top)."""
    if view not in VIEWS:
        raise ValueError(f"view must be one of {VIEWS}, got {view!r}")
    layers = [ly for ly in _prepare(layers, max_points) if len(ly.xyz)]
    if not layers:
        raise ValueError("nothing to render: no finite points")
    n = sum(len(ly.xyz) for ly in layers)
    path = Path(path)
    try:
        if stack and len(layers) > 1:
            _render_pyvista_stacked(layers, path, view, title, window)
        else:
            _render_pyvista(layers, path, view, title, scalar_label, cmap, clim, window)
        return Render(path, "pyvista", n)
    except Exception as exc:  # OpenGL unavailable: draw the same view with matplotlib
        log.warning("PyVista off-screen rendering failed (%s); using matplotlib", exc)
        _render_matplotlib(layers, path, view, title, scalar_label, cmap, clim)
        return Render(path, "matplotlib", n)


def _clim(layers: list[Layer], clim):
    if clim is not None:
        return clim
    vals = np.concatenate([ly.scalars for ly in layers if ly.scalars is not None] or [np.zeros(1)])
    lo, hi = np.percentile(vals, [1, 99]) if vals.size else (0.0, 1.0)
    return (float(lo), float(hi if hi > lo else lo + 1e-9))


def _render_pyvista(layers, path: Path, view, title, scalar_label, cmap, clim, window) -> None:
    _ensure_offscreen_backend()
    import pyvista as pv

    clim = _clim(layers, clim)
    plotter = pv.Plotter(off_screen=True, window_size=list(window))
    try:
        plotter.set_background("white")
        bar_done = False
        for ly in layers:
            cloud = pv.PolyData(np.ascontiguousarray(ly.xyz))
            kw = dict(point_size=ly.point_size, render_points_as_spheres=False, label=ly.label or None)
            if ly.scalars is not None:
                cloud["s"] = ly.scalars
                kw.update(scalars="s", cmap=cmap, clim=clim, show_scalar_bar=not bar_done,
                          scalar_bar_args={"title": scalar_label or " ", "color": "black",
                                           "vertical": True, "position_x": 0.88, "position_y": 0.1})
                bar_done = True
            else:
                kw.update(color=ly.color or "steelblue")
            plotter.add_mesh(cloud, **kw)
        if any(ly.label for ly in layers if ly.scalars is None):
            plotter.add_legend(bcolor="white", face="rectangle", size=(0.26, 0.12), loc="upper left")
        if title:
            plotter.add_text(title, font_size=10, color="black")
        _set_view(plotter, view)
        img = plotter.screenshot(return_img=True)
    finally:
        plotter.close()
    import matplotlib.image as mpimg

    with atomic_path(path) as tmp:
        mpimg.imsave(tmp, img, format="png")


def _set_view(plotter, view: str) -> None:
    if view == "top":
        plotter.view_xy()
    elif view == "side":
        plotter.view_xz()
    else:
        plotter.view_isometric()
    plotter.reset_camera()


def _render_pyvista_stacked(layers, path: Path, view, title, window) -> None:
    """One-colour layers rendered separately from one camera, composited in order (last on top)."""
    _ensure_offscreen_backend()
    import pyvista as pv

    clouds = [pv.PolyData(np.ascontiguousarray(ly.xyz)) for ly in layers]
    plotter = pv.Plotter(off_screen=True, window_size=list(window))
    try:  # the camera that frames every layer
        for c in clouds:
            plotter.add_mesh(c, point_size=1)
        _set_view(plotter, view)
        camera = plotter.camera_position
    finally:
        plotter.close()
    out = np.ones((window[1], window[0], 3))
    for k, (ly, cloud) in enumerate(zip(layers, clouds, strict=True)):
        plotter = pv.Plotter(off_screen=True, window_size=list(window))
        try:
            plotter.add_mesh(cloud, point_size=ly.point_size, render_points_as_spheres=False,
                             color=ly.color or "steelblue")
            if k == len(layers) - 1:
                plotter.add_legend(labels=[(x.label, x.color or "steelblue") for x in layers if x.label][::-1],
                                   bcolor="white", face="rectangle", size=(0.26, 0.12), loc="upper left")
                if title:
                    plotter.add_text(title, font_size=10, color="black")
            plotter.camera_position = camera
            img = np.asarray(plotter.screenshot(transparent_background=True, return_img=True), dtype=float) / 255.0
        finally:
            plotter.close()
        if img.shape[:2] != out.shape[:2]:
            raise RuntimeError(f"stacked render sizes differ: {img.shape} vs {out.shape}")
        a = img[..., 3:4]
        out = out * (1 - a) + img[..., :3] * a
    import matplotlib.image as mpimg

    with atomic_path(path) as tmp:
        mpimg.imsave(tmp, np.clip(out, 0, 1), format="png")


def _render_matplotlib(layers, path: Path, view, title, scalar_label, cmap, clim) -> None:
    from reports.figures import new_figure, save_png

    axes = {"top": (0, 1), "side": (0, 2), "iso": (0, 1)}[view]
    clim = _clim(layers, clim)
    fig, ax = new_figure(8, 5.5)
    sc = None
    for ly in layers:
        u, v = ly.xyz[:, axes[0]], ly.xyz[:, axes[1]]
        if ly.scalars is not None:
            sc = ax.scatter(u, v, c=ly.scalars, s=0.3, cmap=cmap, vmin=clim[0], vmax=clim[1],
                            linewidths=0, rasterized=True)
        else:
            ax.scatter(u, v, s=0.3, color=ly.color or "steelblue", linewidths=0, label=ly.label,
                       rasterized=True)
    if sc is not None:
        fig.colorbar(sc, ax=ax, label=scalar_label)
    if any(ly.label for ly in layers if ly.scalars is None):
        ax.legend(markerscale=20, fontsize=8)
    ax.set_aspect("equal")
    ax.set_xlabel("xyz"[axes[0]] + " (m)")
    ax.set_ylabel("xyz"[axes[1]] + " (m)")
    ax.set_title(title, fontsize=10)
    save_png(fig, path)
