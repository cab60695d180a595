"""Angular coverage of a field of view against integration time, and range statistics.

The paper's claims (abstract, §3, Fig. 9–11): the Livox Mid-40 keeps its non-repetitive
pattern behind the spinning mirror, so the rig's 38.4° × 360° field of view fills up with
integration time, while a VLP-16's repetitive 16 rings never do; and the rig reaches ranges
beyond 150 m. Coverage is the share of equal-area cells of the nominal field of view hit by at
least one ray within the integration time.

Cells are exactly equal-area: for a cone (the bare Livox) a square grid on the Lambert
azimuthal equal-area projection about the optical axis; for a band about a rotation axis (the
mirror rig, the VLP-16) a grid in (azimuth, sin elevation) — Lambert's cylindrical equal-area
projection. A cell belongs to the field of view when its centre does. Directions come as
arrays (N,3) with their times (N,) — e.g. from :mod:`toolkit.sim` — in the sensor's frame.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from toolkit.errors import InputError
from toolkit.evaluation.figures import close, new_figure, save_figure
from toolkit.io.atomic import atomic_path, write_json_atomic

log = logging.getLogger(__name__)

#: the largest cell grid built (cells of the square/band grid, inside the field of view or not),
#: checked before anything is allocated: 0.5° cells of the rig's band are ~60 k, the 0.2° default
#: ~0.4 M; at the limit `evaluate coverage` with the three simulated sensors and their maps
#: peaked at 0.71 GB RSS (issue 18 asked for < 1 GiB; 0.005° had asked for 6.7 GB)
MAX_GRID_CELLS = 4_000_000
_BYTES_PER_CELL = 180  # that run's peak RSS per cell of the largest grid, for the error message


@dataclass(frozen=True)
class FieldOfView:
    """A cone (``half_angle``) about `axis` or a band of elevations about it (``el_min``..``el_max``,
    measured from the plane perpendicular to the axis). Angles in radians."""

    kind: str
    axis: tuple[float, float, float]
    half_angle: float = 0.0
    el_min: float = 0.0
    el_max: float = 0.0

    @classmethod
    def cone(cls, axis: Sequence[float], half_angle_deg: float) -> FieldOfView:
        return cls("cone", tuple(float(v) for v in axis), half_angle=math.radians(half_angle_deg))

    @classmethod
    def band(cls, axis: Sequence[float], el_min_deg: float, el_max_deg: float) -> FieldOfView:
        if el_max_deg <= el_min_deg:
            raise ValueError("band needs el_max > el_min")
        return cls("band", tuple(float(v) for v in axis), el_min=math.radians(el_min_deg),
                   el_max=math.radians(el_max_deg))

    @property
    def solid_angle(self) -> float:
        """Solid angle in steradians."""
        if self.kind == "cone":
            return 2 * math.pi * (1 - math.cos(self.half_angle))
        return 2 * math.pi * (math.sin(self.el_max) - math.sin(self.el_min))

    def describe(self) -> str:
        if self.kind == "cone":
            return f"cone {math.degrees(2 * self.half_angle):.1f}° about {list(self.axis)}"
        return (f"band {math.degrees(self.el_min):+.1f}°..{math.degrees(self.el_max):+.1f}° × 360° "
                f"about {list(self.axis)}")

    def frame(self) -> np.ndarray:
        """Rows: two unit vectors perpendicular to the axis, then the axis."""
        a = np.asarray(self.axis, dtype=float)
        a = a / np.linalg.norm(a)
        helper = np.eye(3)[int(np.argmin(np.abs(a)))]
        u = np.cross(a, helper)
        u /= np.linalg.norm(u)
        return np.vstack([u, np.cross(a, u), a])

    def angles(self, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(azimuth about the axis, elevation from the perpendicular plane) of unit directions."""
        d = np.asarray(directions, dtype=float)
        d = d / np.linalg.norm(d, axis=1, keepdims=True)
        local = d @ self.frame().T
        return np.arctan2(local[:, 1], local[:, 0]), np.arcsin(np.clip(local[:, 2], -1, 1))

    def contains(self, directions: np.ndarray) -> np.ndarray:
        _, el = self.angles(directions)
        if self.kind == "cone":
            return el >= math.pi / 2 - self.half_angle
        return (el >= self.el_min) & (el <= self.el_max)


LIVOX_MID40 = FieldOfView.cone((1, 0, 0), 19.2)
"""The bare Livox Mid-40: 38.4° circular about +X."""
MIRROR_RIG = FieldOfView.band((1, 0, 0), -34.5, 3.9)
"""The nominal rig (DESIGN.md §3): a 38.4° band all around the Livox X axis."""
VLP16 = FieldOfView.band((0, 0, 1), -15.0, 15.0)
"""Velodyne VLP-16: ±15° × 360° about its Z axis."""


class CellGrid:
    """Equal-area cells of a field of view at a nominal angular `resolution` (radians)."""

    def __init__(self, fov: FieldOfView, resolution: float):
        if not (math.isfinite(resolution) and resolution > 0):
            raise InputError(f"coverage resolution must be a positive finite angle, got {math.degrees(resolution)}°")
        self.fov = fov
        self.resolution = float(resolution)
        cells = self.cells_needed(fov, resolution)
        if cells > MAX_GRID_CELLS:
            raise InputError(
                f"coverage resolution {math.degrees(resolution):g}° needs {cells:,.0f} cells "
                f"(~{cells * _BYTES_PER_CELL / 2**30:.1f} GiB) for the {fov.describe().split(' about')[0]} field of "
                f"view; the limit is {MAX_GRID_CELLS:,} cells (~{MAX_GRID_CELLS * _BYTES_PER_CELL / 2**30:.1f} GiB): "
                f"use a resolution of at least {math.degrees(resolution) * math.sqrt(cells / MAX_GRID_CELLS):.3g}°")
        self.shape = self.grid_shape(fov, resolution)
        if fov.kind == "cone":
            r_max = 2 * math.sin(fov.half_angle / 2)  # Lambert azimuthal radius of the rim
            self.n = self.shape[0] // 2
            c = (np.arange(2 * self.n) - self.n + 0.5) * resolution
            X, Y = np.meshgrid(c, c, indexing="ij")
            self.inside = np.hypot(X, Y) <= r_max
        else:
            self.n_az, self.n_s = self.shape
            self.s_lo, self.s_hi = math.sin(fov.el_min), math.sin(fov.el_max)
            s_c = self.s_lo + (np.arange(self.n_s) + 0.5) * (self.s_hi - self.s_lo) / self.n_s
            self.inside = np.broadcast_to((s_c >= self.s_lo) & (s_c <= self.s_hi), self.shape).copy()
        self.n_cells = int(self.inside.sum())

    @staticmethod
    def grid_shape(fov: FieldOfView, resolution: float) -> tuple[int, int]:
        """Shape of the cell grid at `resolution` (radians): a square of Lambert azimuthal cells
        around a cone's rim, or azimuth × sin(elevation) cells of a band."""
        if fov.kind == "cone":
            n = int(math.ceil(2 * math.sin(fov.half_angle / 2) / resolution))  # rim radius / resolution
            return (2 * n, 2 * n)
        return (int(math.ceil(2 * math.pi / resolution)),
                int(math.ceil((math.sin(fov.el_max) - math.sin(fov.el_min)) / resolution)))

    @staticmethod
    def cells_needed(fov: FieldOfView, resolution: float) -> int:
        """Cells of the grid a `resolution` (radians) asks for, before any is allocated."""
        rows, cols = CellGrid.grid_shape(fov, resolution)
        return rows * cols

    @property
    def cell_solid_angle(self) -> float:
        if self.fov.kind == "cone":
            return self.resolution**2
        return (2 * math.pi / self.n_az) * (self.s_hi - self.s_lo) / self.n_s

    def cell_index(self, directions: np.ndarray) -> np.ndarray:
        """Flat cell index of each direction, −1 outside the field of view."""
        az, el = self.fov.angles(directions)
        if self.fov.kind == "cone":
            r = 2 * np.sin((math.pi / 2 - el) / 2)
            i = np.floor(r * np.cos(az) / self.resolution).astype(np.int64) + self.n
            j = np.floor(r * np.sin(az) / self.resolution).astype(np.int64) + self.n
            ok = (i >= 0) & (i < self.shape[0]) & (j >= 0) & (j < self.shape[1])
        else:
            s = np.sin(el)
            i = np.floor((az + math.pi) / (2 * math.pi) * self.n_az).astype(np.int64) % self.n_az
            # Rays on the band's edges belong to it (rounding must not push them out).
            ok = (el >= self.fov.el_min - 1e-12) & (el <= self.fov.el_max + 1e-12)
            j = np.clip(np.floor((s - self.s_lo) / (self.s_hi - self.s_lo) * self.n_s).astype(np.int64),
                        0, self.n_s - 1)
        flat = np.where(ok, i * self.shape[1] + np.where(ok, j, 0), -1)
        inside = np.zeros(flat.shape, dtype=bool)
        inside[ok] = self.inside.ravel()[flat[ok]]
        return np.where(inside, flat, -1)


@dataclass
class SensorCoverage:
    """Coverage of one sensor's field of view against integration time."""

    name: str
    fov: FieldOfView
    resolution_deg: float
    n_cells: int
    n_rays: int
    duration: float
    times: np.ndarray  # integration times, s
    coverage: np.ndarray  # share of the FOV's cells hit within each time
    first_hit: np.ndarray = field(repr=False)  # (n_cells_total,) s, inf where never hit
    grid: CellGrid = field(repr=False)
    extent: dict = field(default_factory=dict)

    def time_to(self, share: float) -> float:
        """Integration time to reach a coverage `share` (NaN if never)."""
        hits = np.sort(self.first_hit[np.isfinite(self.first_hit)])
        k = int(math.ceil(share * self.n_cells))
        return float(hits[k - 1]) if 0 < k <= hits.size else math.nan

    def summary(self) -> dict:
        return {"fov": self.fov.describe(), "fov_solid_angle_sr": self.fov.solid_angle,
                "resolution_deg": self.resolution_deg, "n_cells": self.n_cells, "n_rays": self.n_rays,
                "duration_s": self.duration, "final_coverage": float(self.coverage[-1]) if self.coverage.size else 0.0,
                "time_to_50pct_s": self.time_to(0.5), "time_to_90pct_s": self.time_to(0.9),
                "time_to_99pct_s": self.time_to(0.99), **self.extent}


@dataclass
class CoverageResult:
    """Coverage curves of several sensors, plus optional range statistics."""

    sensors: dict[str, SensorCoverage]
    ranges: dict[str, dict] = field(default_factory=dict)

    def summary(self) -> dict:
        return {"sensors": {k: v.summary() for k, v in self.sensors.items()}, "ranges": self.ranges}

    def save(self, outdir: str | os.PathLike) -> dict[str, Path]:
        """Write ``coverage.json``, ``coverage.csv`` (sensor, t_s, coverage) and the figures
        ``coverage.png/.svg`` (coverage vs time) and ``coverage_map_<sensor>.png/.svg``."""
        import pandas as pd

        out = Path(outdir)
        out.mkdir(parents=True, exist_ok=True)
        paths = {"json": out / "coverage.json", "csv": out / "coverage.csv"}
        write_json_atomic(paths["json"], self.summary())
        df = pd.concat([pd.DataFrame({"sensor": k, "t_s": v.times, "coverage": v.coverage})
                        for k, v in self.sensors.items()], ignore_index=True)
        with atomic_path(paths["csv"]) as tmp:
            df.to_csv(tmp, index=False)
        fig = self.figure()
        paths["png"], _ = save_figure(fig, out, "coverage")
        close(fig)
        for k, v in self.sensors.items():
            fig = coverage_map(v)
            paths[f"map_{k}"], _ = save_figure(fig, out, f"coverage_map_{_safe(k)}")
            close(fig)
        return paths

    def figure(self):
        fig = new_figure(6.8, 4.2)
        ax = fig.add_subplot()
        for k, v in self.sensors.items():
            ok = v.times > 0
            ax.plot(v.times[ok], 100 * v.coverage[ok], label=f"{k} ({v.fov.describe().split(' about')[0]})")
        ax.set_xscale("log")
        ax.set_xlabel("integration time [s]")
        ax.set_ylabel("field of view covered [%]")
        ax.set_ylim(0, 100)
        res = {v.resolution_deg for v in self.sensors.values()}
        ax.set_title(f"angular coverage, {'/'.join(f'{r:g}' for r in sorted(res))}° cells")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(loc="best", fontsize=8)
        return fig


def angular_coverage(
    directions: np.ndarray,
    times: np.ndarray,
    fov: FieldOfView,
    resolution_deg: float = 0.5,
    eval_times: np.ndarray | None = None,
    name: str = "sensor",
) -> SensorCoverage:
    """Coverage of `fov` by rays `directions` (N,3) fired at `times` (N,), against
    integration time (from the first ray). `eval_times` default: 60 log-spaced times up to the
    full duration."""
    d = np.asarray(directions, dtype=float)
    t = np.asarray(times, dtype=float).reshape(-1)
    if d.ndim != 2 or d.shape[1] != 3 or d.shape[0] != t.shape[0]:
        raise ValueError(f"directions (N,3) and times (N,) expected, got {d.shape} and {t.shape}")
    grid = CellGrid(fov, math.radians(resolution_deg))
    t_rel = t - t.min() if t.size else t
    duration = float(t_rel.max()) if t.size else 0.0
    idx = grid.cell_index(d) if d.size else np.zeros(0, dtype=np.int64)
    first = np.full(grid.inside.size, np.inf)
    ok = idx >= 0
    np.minimum.at(first, idx[ok], t_rel[ok])
    hits = np.sort(first[np.isfinite(first)])
    if eval_times is None:
        lo = max(duration / 1e4, 1e-4)
        eval_times = np.concatenate([[0.0], np.geomspace(lo, max(duration, lo), 60)]) if duration > 0 else np.zeros(1)
    eval_times = np.asarray(eval_times, dtype=float)
    cov = np.searchsorted(hits, eval_times, side="right") / max(grid.n_cells, 1)
    return SensorCoverage(name=name, fov=fov, resolution_deg=resolution_deg, n_cells=grid.n_cells,
                          n_rays=int(d.shape[0]), duration=duration, times=eval_times, coverage=cov,
                          first_hit=first, grid=grid, extent=angular_extent(d, fov))


def angular_extent(directions: np.ndarray, fov: FieldOfView, az_bins: int = 360) -> dict:
    """Observed extent: for a cone the full apex angle (2 × max off-axis); for a band the
    elevation range and the share of 1° azimuth sectors hit (degrees)."""
    if directions.size == 0:
        return {}
    az, el = fov.angles(directions)
    if fov.kind == "cone":
        return {"observed_apex_deg": float(2 * np.degrees(np.pi / 2 - el.min()))}
    sec = np.unique(np.floor((az + np.pi) / (2 * np.pi) * az_bins).astype(int) % az_bins)
    return {"observed_el_min_deg": float(np.degrees(el.min())), "observed_el_max_deg": float(np.degrees(el.max())),
            "observed_el_span_deg": float(np.degrees(el.max() - el.min())),
            "azimuth_sectors_hit": float(sec.size / az_bins)}


def coverage_comparison(
    sensors: Mapping[str, tuple[np.ndarray, np.ndarray, FieldOfView]],
    resolution_deg: float = 0.5,
    eval_times: np.ndarray | None = None,
    ranges: Mapping[str, np.ndarray] | None = None,
) -> CoverageResult:
    """Coverage of several sensors — name → (directions, times, fov) — on a common time grid
    (up to the longest duration), with optional range statistics per sensor."""
    if eval_times is None:
        dur = max((float(np.ptp(t)) if len(t) else 0.0) for _, t, _ in sensors.values())
        lo = max(dur / 1e4, 1e-4)
        eval_times = np.concatenate([[0.0], np.geomspace(lo, max(dur, lo), 60)])
    res = {k: angular_coverage(d, t, f, resolution_deg, eval_times, name=k) for k, (d, t, f) in sensors.items()}
    rs = {k: range_statistics(v) for k, v in (ranges or {}).items()}
    return CoverageResult(res, rs)


def range_statistics(ranges: np.ndarray, thresholds_m: Sequence[float] = (50.0, 100.0, 150.0)) -> dict:
    """Count, median, percentiles (95, 99, 99.9), max and the share beyond each threshold of
    the measured ranges (non-finite and non-positive = no return, counted separately)."""
    r = np.asarray(ranges, dtype=float).ravel()
    ok = np.isfinite(r) & (r > 0)
    v = r[ok]
    out = {"count": int(v.size), "no_return": int((~ok).sum())}
    if v.size == 0:
        return out
    p = np.percentile(v, [50, 95, 99, 99.9])
    out.update({"median_m": float(p[0]), "p95_m": float(p[1]), "p99_m": float(p[2]), "p99_9_m": float(p[3]),
                "max_m": float(v.max())})
    out["share_beyond"] = {f"{t:g}": float(np.count_nonzero(v > t) / v.size) for t in thresholds_m}
    out["count_beyond"] = {f"{t:g}": int(np.count_nonzero(v > t)) for t in thresholds_m}
    return out


def coverage_map(sc: SensorCoverage):
    """Sky map of first-hit times of the field of view's cells (white: never hit)."""
    fig = new_figure(7.0, 3.8 if sc.fov.kind == "band" else 5.6)
    ax = fig.add_subplot()
    img = np.where(sc.grid.inside.ravel(), sc.first_hit, np.nan).reshape(sc.grid.shape)
    img = np.where(np.isinf(img), np.nan, img)
    if sc.fov.kind == "cone":
        r = sc.grid.n * sc.grid.resolution
        im = ax.imshow(img.T, origin="lower", extent=(-r, r, -r, r), cmap="viridis", interpolation="nearest")
        ax.set_xlabel("Lambert azimuthal x = 2 sin(θ/2) cos φ (θ off-axis angle) [unitless]")
        ax.set_ylabel("Lambert azimuthal y = 2 sin(θ/2) sin φ [unitless]")
        ax.set_aspect("equal")
    else:
        im = ax.imshow(img.T, origin="lower", aspect="auto", cmap="viridis", interpolation="nearest",
                       extent=(-180, 180, sc.grid.s_lo, sc.grid.s_hi))
        ax.set_xlabel("azimuth about the axis [°]")
        ax.set_ylabel("sin(elevation) [unitless]")
    fig.colorbar(im, ax=ax, label="first hit [s]")
    ax.set_title(f"{sc.name}: {100 * sc.coverage[-1]:.1f}% of {sc.n_cells} cells after {sc.duration:.2f} s")
    return fig


def _safe(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in name)


SENSORS = ("livox", "rig", "vlp16")


def pattern_directions(sensor: str, seconds: float, rpm: float | None = None) -> tuple[np.ndarray, np.ndarray, FieldOfView]:
    """Simulated ray directions of a sensor in its own frame: (times, directions, nominal FOV).

    ``livox``: the bare Mid-40 (:func:`toolkit.sim.livox.livox_pattern`); ``rig``: the same rays
    reflected by the nominal mirror spinning at `rpm` (default 100) — r = b − 2(b·n_θ)n_θ,
    DESIGN.md §3; ``vlp16``: 16 lasers, 55.296 µs firing sequences, head at `rpm` (default 600).
    """
    from toolkit.sim import livox

    if sensor not in SENSORS:
        raise ValueError(f"unknown sensor {sensor!r}; choose from {SENSORS}")
    if sensor in ("livox", "rig"):
        t, b = livox.livox_pattern(seconds)
        if sensor == "livox":
            return t, b, LIVOX_MID40
        from toolkit.geometry.mirror import axis_pose, mirror_plane_at, nominal_mirror_plane

        theta = 2 * np.pi * (100.0 if rpm is None else rpm) / 60.0 * t
        planes = mirror_plane_at(nominal_mirror_plane(), axis_pose(), theta)
        n = planes[:, :3]
        r = b - 2.0 * np.einsum("ij,ij->i", b, n)[:, None] * n
        return t, r, MIRROR_RIG
    from toolkit.sim import vlp16

    n_seq = int(seconds * 1e6 / vlp16.SEQUENCE_US)
    t = (np.arange(n_seq)[:, None] * vlp16.SEQUENCE_US + np.arange(16)[None, :] * vlp16.LASER_US) * 1e-6
    az = (360.0 * (600.0 if rpm is None else rpm) / 60.0 * t) % 360.0
    d = vlp16.firing_directions(az, np.broadcast_to(np.arange(16), t.shape))
    return t.ravel(), d.reshape(-1, 3), VLP16
