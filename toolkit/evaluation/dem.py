"""Cloud against a DEM: vertical differences, cross sections, gap filling (paper Fig. 19–22).

``dz = z_cloud − DEM(x, y)`` with the DEM interpolated bilinearly between cell centres
(GeoTIFF pixel-is-area), after bringing the cloud into the DEM's CRS with pyproj. A point is
excluded (``dz`` NaN) when it lies outside the square of its four surrounding cell centres —
outside the DEM or in its outer half-cell border, no extrapolation — or when any of those four
cells is nodata. Cross sections (Fig. 20–21) collect the points within a corridor around a
polyline and the DEM profile along it; chainage is measured along the polyline, with
GeographicLib geodesic lengths when the DEM's CRS is geographic. Gap filling (Fig. 22) writes
the cloud's mean height into the DEM's nodata cells that the cloud covers.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from toolkit.errors import InputError
from toolkit.evaluation.figures import close, new_figure, save_figure
from toolkit.evaluation.stats import distance_statistics, fixed
from toolkit.io.atomic import atomic_path, write_json_atomic
from toolkit.io.dem import DEM, write_dem

log = logging.getLogger(__name__)

_PLOT_MAX_POINTS = 300_000


def bilinear(dem: DEM, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """DEM heights at (x, y) by bilinear interpolation between cell centres.

    Returns (values, valid); values are NaN where invalid: outside the cell-centre grid
    (no extrapolation) or with a nodata cell among the four neighbours.
    """
    fr, fc = dem.fractional_index(x, y)
    h, w = dem.full_shape or dem.z.shape
    # A point exactly on the last row/column of centres uses the last full cell.
    r0 = np.where(fr == h - 1, h - 2, np.floor(fr)).astype(np.int64)
    c0 = np.where(fc == w - 1, w - 2, np.floor(fc)).astype(np.int64)
    inside = (fr >= 0) & (fc >= 0) & (r0 <= h - 2) & (c0 <= w - 2) & np.isfinite(fr) & np.isfinite(fc)
    r0 = np.where(inside, r0, 0)
    c0 = np.where(inside, c0, 0)
    tr = fr - r0
    tc = fc - c0
    z = dem.z
    oy, ox = dem.offset
    if oy or ox or dem.full_shape is not None:  # a window of the raster (io.dem.read_dem_window)
        # fr - r0 above used the full raster's indices, so the weights are those of the whole DEM;
        # only the lookup moves into the window.
        r0 = np.where(inside, r0 - oy, 0)
        c0 = np.where(inside, c0 - ox, 0)
        if inside.any() and (r0[inside].min() < 0 or c0[inside].min() < 0 or r0[inside].max() > z.shape[0] - 2
                             or c0[inside].max() > z.shape[1] - 2):
            raise ValueError("bilinear: point outside the DEM window it was given")
        if not inside.any():  # (also for an empty window) nothing to interpolate
            return np.full(inside.shape, np.nan), inside
    z00, z01, z10, z11 = z[r0, c0], z[r0, c0 + 1], z[r0 + 1, c0], z[r0 + 1, c0 + 1]
    val = (z00 * (1 - tr) * (1 - tc) + z01 * (1 - tr) * tc + z10 * tr * (1 - tc) + z11 * tr * tc)
    valid = inside & np.isfinite(val)
    return np.where(valid, val, np.nan), valid


def to_dem_crs(xyz: np.ndarray, cloud_crs, dem_crs) -> np.ndarray:
    """Cloud coordinates in the DEM's CRS (pyproj, x = easting/longitude). When either CRS is
    unknown the cloud is taken to be in the DEM's CRS already (same grid)."""
    from pyproj import CRS, Transformer
    from pyproj.exceptions import CRSError

    xyz = np.asarray(xyz, dtype=float)
    if cloud_crs is None or dem_crs is None:
        if cloud_crs is not None:
            log.warning("DEM has no CRS: assuming the cloud (%s) is on the DEM's grid", cloud_crs)
        return xyz
    try:
        src = CRS.from_user_input(cloud_crs)
    except CRSError as exc:
        raise InputError(f"cloud CRS {cloud_crs!r} not understood: {exc}") from None
    dst = CRS.from_user_input(dem_crs)
    if src == dst:
        return xyz
    tf = Transformer.from_crs(src, dst, always_xy=True)
    x, y, z = tf.transform(xyz[:, 0], xyz[:, 1], xyz[:, 2])
    return np.column_stack([x, y, z])


@dataclass
class CrossSection:
    """Points in a corridor around a polyline and the DEM profile along it (Fig. 20–21)."""

    name: str
    polyline: np.ndarray  # (K,2) in the DEM's CRS
    width: float  # full corridor width, metres
    chainage: np.ndarray  # (n,) metres along the polyline of each corridor point
    offset: np.ndarray  # (n,) signed metres from the polyline (left positive)
    z: np.ndarray  # (n,) heights of the corridor points
    index: np.ndarray  # (n,) indices into the cloud
    dem_chainage: np.ndarray  # (m,) metres
    dem_z: np.ndarray  # (m,) DEM heights (NaN over nodata)
    length: float
    geodesic: bool

    def dz(self, dem: DEM, xy: np.ndarray) -> np.ndarray:
        """Vertical differences of the corridor points (for tables)."""
        v, _ = bilinear(dem, xy[self.index, 0], xy[self.index, 1])
        return self.z - v

    def figure(self):
        fig = new_figure(8.0, 3.6)
        ax = fig.add_subplot()
        ax.plot(self.dem_chainage, self.dem_z, color="k", lw=1.2, label="DEM")
        # the points are raster in the SVG (axes, text and the DEM line stay vector): one <path> per
        # point made the SVG ~1 MB per 10 k points and slow to write and to render
        ax.scatter(self.chainage, self.z, s=2, c="#d62728", lw=0, label="system", rasterized=True)
        ax.set_xlabel("chainage [m]" + (" (geodesic)" if self.geodesic else ""))
        ax.set_ylabel("height [m]")
        ax.set_title(f"cross section {self.name}: {self.z.size} points within ±{self.width / 2:g} m")
        ax.legend(loc="best", markerscale=4)
        return fig


@dataclass
class DEMResult:
    """Vertical cloud–DEM differences, their statistics and the cross sections."""

    dz: np.ndarray  # (N,) NaN where excluded, input order
    statistics: dict
    xyz: np.ndarray = field(repr=False)  # cloud in the DEM's CRS
    dem: DEM = field(repr=False)
    cross_sections: list[CrossSection] = field(default_factory=list)

    def summary(self) -> dict:
        """``dem.json``: count, excluded, mean, std, median, rms (metres) and more."""
        s = dict(self.statistics)
        s["excluded"] = int(np.count_nonzero(~np.isfinite(self.dz)))
        s["cross_sections"] = [{"name": c.name, "n_points": int(c.z.size), "length_m": c.length,
                                "width_m": c.width, "geodesic": c.geodesic,
                                "dz": _small_stats(c.dz(self.dem, self.xyz))} for c in self.cross_sections]
        return s

    def save(self, outdir: str | os.PathLike) -> dict[str, Path]:
        """Write ``dem.json``, ``differences.parquet`` (column ``dz``), the difference map
        ``dem_difference.png/.svg`` and ``cross_section_<name>.png/.svg`` + ``.csv``."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        out = Path(outdir)
        out.mkdir(parents=True, exist_ok=True)
        paths = {"json": out / "dem.json", "parquet": out / "differences.parquet"}
        write_json_atomic(paths["json"], self.summary())
        with atomic_path(paths["parquet"]) as tmp:
            pq.write_table(pa.table({"dz": np.asarray(self.dz, dtype=np.float64)}), tmp)
        fig = self.difference_map()
        paths["map"], _ = save_figure(fig, out, "dem_difference")
        close(fig)
        for cs in self.cross_sections:
            stem = "cross_section_" + "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in cs.name)
            fig = cs.figure()
            paths[stem], _ = save_figure(fig, out, stem)
            close(fig)
            import pandas as pd

            with atomic_path(out / f"{stem}.csv") as tmp:
                pd.DataFrame({"chainage_m": cs.chainage, "offset_m": cs.offset, "z": cs.z,
                              "dz": cs.dz(self.dem, self.xyz), "index": cs.index}).to_csv(tmp, index=False)
        return paths

    def difference_map(self):
        """Fig. 19: DEM in grey, the cloud's points coloured by dz."""
        fig = new_figure(7.5, 6.0)
        ax = fig.add_subplot()
        xmin, ymin, xmax, ymax = self.dem.bounds()
        t = self.dem.transform
        z = self.dem.z if t.e < 0 else self.dem.z[::-1]
        ax.imshow(z, cmap="gray", extent=(xmin, xmax, ymin, ymax), origin="upper", interpolation="nearest")
        ok = np.flatnonzero(np.isfinite(self.dz))
        if ok.size > _PLOT_MAX_POINTS:
            ok = ok[:: int(math.ceil(ok.size / _PLOT_MAX_POINTS))]
        if ok.size:
            lim = float(np.percentile(np.abs(self.dz[ok]), 98)) or 1e-3
            sc = ax.scatter(self.xyz[ok, 0], self.xyz[ok, 1], c=self.dz[ok], s=1, cmap="jet", vmin=-lim, vmax=lim,
                            lw=0, rasterized=True)  # raster in the SVG: up to 300 k markers
            fig.colorbar(sc, ax=ax, label="dz = cloud − DEM [m]")
        for cs in self.cross_sections:
            ax.plot(cs.polyline[:, 0], cs.polyline[:, 1], "m-", lw=1)
            ax.annotate(cs.name, cs.polyline[0], color="m")
        xlabel, ylabel = axis_labels(self.dem.crs)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.ticklabel_format(useOffset=False, style="plain")
        ax.tick_params(axis="x", labelrotation=30)
        s = self.statistics
        ax.set_title(f"cloud − DEM: n={s['count']}, median {_metres(s['median'])}, rms {_metres(s['rms'])}")
        return fig


def _metres(v: float) -> str:
    """v in m with 3 decimals, without a negative zero ("-0.000 m" reads as a bias)."""
    return f"{fixed(v, 3)} m"


def axis_labels(crs) -> tuple[str, str]:
    """Map-axis labels that name the DEM's CRS and its unit (a DEM without a CRS says so)."""
    if crs is None:
        return "x [DEM grid units; no CRS in the file]", "y [DEM grid units; no CRS in the file]"
    try:
        axes = crs.axis_info
        name = crs.name
    except AttributeError:
        return "x", "y"
    if crs.is_geographic:
        return f"longitude [°] ({name})", f"latitude [°] ({name})"
    unit = axes[0].unit_name if axes else "unit"
    unit = {"metre": "m", "meter": "m", "US survey foot": "US ft", "foot": "ft"}.get(unit, unit)
    return f"easting [{unit}] ({name})", f"northing [{unit}]"


def dem_differences(
    xyz: np.ndarray,
    dem: DEM,
    cloud_crs=None,
    polylines: Sequence[np.ndarray] | None = None,
    corridor_width: float = 2.0,
    names: Sequence[str] | None = None,
    allow_empty: bool = False,
) -> DEMResult:
    """Vertical differences of a cloud (N,3) to `dem` (see module doc) and, for each polyline
    ((K,2) in the DEM's CRS), a cross section of full width `corridor_width` metres.
    No point on the DEM (wrong CRS, other area, all nodata under the cloud) is an InputError
    unless `allow_empty`."""
    P = np.asarray(xyz, dtype=float)
    if P.ndim != 2 or P.shape[1] != 3:
        raise ValueError(f"cloud points must be (N,3), got {P.shape}")
    P = to_dem_crs(P, cloud_crs, dem.crs)
    v, valid = bilinear(dem, P[:, 0], P[:, 1])
    dz = np.where(valid, P[:, 2] - v, np.nan)
    stats = distance_statistics(dz)
    if stats["count"] == 0 and not allow_empty:
        raise InputError(no_overlap_message(P, dem, cloud_crs))
    res = DEMResult(dz=dz, statistics=stats, xyz=P, dem=dem)
    for i, pl in enumerate(polylines or []):
        name = names[i] if names is not None else f"S{i + 1}"
        res.cross_sections.append(cross_section(P, dem, pl, corridor_width, name))
    log.info("dem: %d of %d points compared, median dz %.3f m", stats["count"], len(P), stats["median"])
    return res


def no_overlap_message(P: np.ndarray, dem: DEM, cloud_crs) -> str:
    """Why no point was compared: the cloud's and the DEM's extents, in the DEM's CRS."""
    fin = np.isfinite(P).all(axis=1)
    ext = (f"[{P[fin, 0].min():.6g}, {P[fin, 1].min():.6g}] – [{P[fin, 0].max():.6g}, {P[fin, 1].max():.6g}]"
           if fin.any() else "no finite point")
    xmin, ymin, xmax, ymax = dem.full_bounds()
    crs = dem.crs.to_string() if dem.crs is not None else "none"
    return (f"no point of the cloud lies on a valid DEM cell: cloud {ext} (CRS {cloud_crs or 'unknown'}, "
            f"brought into the DEM's), DEM [{xmin:.6g}, {ymin:.6g}] – [{xmax:.6g}, {ymax:.6g}] (CRS {crs}); "
            f"check the CRS (--cloud-crs) and that the DEM covers the cloud")


def cross_section(xyz: np.ndarray, dem: DEM, polyline: np.ndarray, width: float, name: str = "S1") -> CrossSection:
    """Points within ``width / 2`` of a polyline (DEM CRS) and the DEM profile along it."""
    pl = np.asarray(polyline, dtype=float)
    if pl.ndim != 2 or pl.shape[1] != 2 or pl.shape[0] < 2:
        raise InputError(f"cross section {name}: polyline needs at least 2 (x, y) vertices, got shape {pl.shape}")
    if not np.isfinite(pl).all():
        raise InputError(f"cross section {name}: polyline has a non-finite coordinate")
    if not (np.isfinite(width) and width > 0):
        raise InputError(f"cross section {name}: corridor width must be positive and finite, got {width}")
    geodesic = bool(dem.crs is not None and dem.crs.is_geographic)
    xy = np.asarray(xyz, dtype=float)[:, :2]
    if geodesic:
        from geographiclib.geodesic import Geodesic

        fwd, inv = _local_metric(pl)
        pl_m = np.column_stack(fwd(pl[:, 0], pl[:, 1]))
        pts_m = np.column_stack(fwd(xy[:, 0], xy[:, 1]))
        g = Geodesic.WGS84
        seg_len = np.array([g.Inverse(pl[k, 1], pl[k, 0], pl[k + 1, 1], pl[k + 1, 0])["s12"]
                            for k in range(len(pl) - 1)])
    else:
        pl_m, pts_m = pl, xy
        seg_len = np.linalg.norm(np.diff(pl, axis=0), axis=1)
    if np.any(seg_len <= 0):
        raise InputError(f"cross section {name}: polyline has repeated vertices")
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])
    best = np.full(len(xy), np.inf)
    chain = np.zeros(len(xy))
    off = np.zeros(len(xy))
    for k in range(len(pl_m) - 1):
        a, b = pl_m[k], pl_m[k + 1]
        ab = b - a
        L2 = ab @ ab
        t = np.clip(((pts_m - a) @ ab) / L2, 0.0, 1.0)
        foot = a + t[:, None] * ab
        dvec = pts_m - foot
        d = np.hypot(dvec[:, 0], dvec[:, 1])
        better = d < best
        best[better] = d[better]
        chain[better] = cum[k] + t[better] * seg_len[k]
        side = np.sign(ab[0] * dvec[:, 1] - ab[1] * dvec[:, 0])
        off[better] = (side * d)[better]
    idx = np.flatnonzero(best <= width / 2)
    order = idx[np.argsort(chain[idx], kind="stable")]
    # DEM profile: about two samples per cell along each segment.
    dem_ch, dem_xy = [], []
    cell_m = _cell_metres(dem, pl)
    for k in range(len(pl) - 1):
        m = max(2, int(math.ceil(2 * seg_len[k] / cell_m)) + 1)
        t = np.linspace(0.0, 1.0, m)
        dem_ch.append(cum[k] + t * seg_len[k])
        if geodesic:
            pm = pl_m[k] + t[:, None] * (pl_m[k + 1] - pl_m[k])
            lon, lat = inv(pm[:, 0], pm[:, 1])
            dem_xy.append(np.column_stack([lon, lat]))
        else:
            dem_xy.append(pl[k] + t[:, None] * (pl[k + 1] - pl[k]))
    dem_ch_a = np.concatenate(dem_ch)
    dem_xy_a = np.vstack(dem_xy)
    dem_z, _ = bilinear(dem, dem_xy_a[:, 0], dem_xy_a[:, 1])
    return CrossSection(name=name, polyline=pl, width=float(width), chainage=chain[order], offset=off[order],
                        z=np.asarray(xyz, dtype=float)[order, 2], index=order, dem_chainage=dem_ch_a,
                        dem_z=dem_z, length=float(cum[-1]), geodesic=geodesic)


@dataclass
class GapFillResult:
    """A DEM whose nodata cells were filled with the cloud's heights (Fig. 22)."""

    dem: DEM
    filled: np.ndarray  # (rows, cols) bool, cells filled from the cloud
    counts: np.ndarray  # (rows, cols) number of cloud points per cell
    original: DEM = field(repr=False)

    def summary(self) -> dict:
        return {"filled_cells": int(self.filled.sum()),
                "remaining_nodata_cells": int(np.count_nonzero(~np.isfinite(self.dem.z))),
                "original_nodata_cells": int(np.count_nonzero(~np.isfinite(self.original.z)))}

    def save(self, outdir: str | os.PathLike, name: str = "dem_filled.tif") -> dict[str, Path]:
        """Write the filled DEM (GeoTIFF/ASC by `name`), ``gap_fill.json`` and ``dem_gap_fill.png/.svg``."""
        out = Path(outdir)
        out.mkdir(parents=True, exist_ok=True)
        paths = {"dem": write_dem(out / name, self.dem), "json": out / "gap_fill.json"}
        write_json_atomic(paths["json"], self.summary())
        fig = new_figure(7.5, 6.0)
        ax = fig.add_subplot()
        xmin, ymin, xmax, ymax = self.dem.bounds()
        flip = self.dem.transform.e > 0
        base = self.original.z[::-1] if flip else self.original.z
        fill = np.where(self.filled, self.dem.z, np.nan)
        fill = fill[::-1] if flip else fill
        ax.imshow(base, cmap="gray", extent=(xmin, xmax, ymin, ymax), interpolation="nearest")
        im = ax.imshow(fill, cmap="viridis", extent=(xmin, xmax, ymin, ymax), interpolation="nearest")
        fig.colorbar(im, ax=ax, label="filled height [m]")
        ax.set_title(f"DEM gap filling: {self.filled.sum()} cells from the system's points")
        paths["png"], _ = save_figure(fig, out, "dem_gap_fill")
        close(fig)
        return paths


def fill_gaps(dem: DEM, xyz: np.ndarray, cloud_crs=None, min_points: int = 1, overwrite: bool = False) -> GapFillResult:
    """Fill nodata cells (or, with `overwrite`, every covered cell) with the mean height of
    the cloud's points falling in each cell (at least `min_points` of them)."""
    P = to_dem_crs(np.asarray(xyz, dtype=float), cloud_crs, dem.crs)
    fr, fc = dem.fractional_index(P[:, 0], P[:, 1])
    r = np.floor(fr + 0.5).astype(np.int64)
    c = np.floor(fc + 0.5).astype(np.int64)
    h, w = dem.z.shape
    ok = (r >= 0) & (r < h) & (c >= 0) & (c < w) & np.isfinite(P[:, 2])
    flat = r[ok] * w + c[ok]
    counts = np.bincount(flat, minlength=h * w).reshape(h, w)
    sums = np.bincount(flat, weights=P[ok, 2], minlength=h * w).reshape(h, w)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = sums / counts
    target = counts >= max(1, int(min_points))
    if not overwrite:
        target &= ~np.isfinite(dem.z)
    z = dem.z.copy()
    z[target] = mean[target]
    return GapFillResult(dem=DEM(z=z, transform=dem.transform, crs=dem.crs), filled=target, counts=counts,
                         original=dem)


def _local_metric(pl: np.ndarray):
    """Azimuthal-equidistant projection centred on the polyline (metres), and its inverse."""
    from pyproj import Transformer

    lon0, lat0 = float(pl[:, 0].mean()), float(pl[:, 1].mean())
    aeqd = f"+proj=aeqd +lat_0={lat0} +lon_0={lon0} +datum=WGS84 +units=m"
    f = Transformer.from_crs("EPSG:4326", aeqd, always_xy=True)
    return f.transform, lambda x, y: f.transform(x, y, direction="INVERSE")


def _cell_metres(dem: DEM, pl: np.ndarray) -> float:
    cx, cy = dem.cell_size
    cell = min(cx, cy)
    if dem.crs is not None and dem.crs.is_geographic:
        cell *= 111_320.0 * max(math.cos(math.radians(float(np.mean(pl[:, 1])))), 1e-3)
    return cell


def _small_stats(v: np.ndarray) -> dict:
    s = distance_statistics(v, percentiles=(), thresholds=())
    return {k: s[k] for k in ("count", "mean", "std", "median", "rms")}
