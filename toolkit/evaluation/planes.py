"""Planar features: accuracy and precision against a reference cloud (paper Table 1, Fig. 4).

For every feature, the reference (TLS) points inside it get a PCA plane — normal = eigenvector
of the smallest eigenvalue, :func:`toolkit.geometry.plane.fit_plane_pca` — oriented towards the
observing sensor; then the signed distances of the reference points (μ_ref = 0 by construction)
and of the system's points to that plane give N(μ, σ) per feature, as in Table 1. The
"cumulative" row pools all features after resampling each one to a common in-plane density
(the paper's note under Table 1: far features are hit by far fewer points).

Sensor used to orient normals and to measure "distance to observation": the feature's own
``sensor`` entry, else the global ``sensor`` argument (or the YAML's top-level ``sensor``); with
no sensor at all the normal is oriented towards the centroid of the whole system cloud (a scan
sees its surfaces from the side its points surround) and the distance is reported as NaN.

Features come from the YAML of DESIGN.md §4 (``box`` or ``center`` + ``radius``), or from
:func:`detect_planar_features` (Open3D RANSAC ``segment_plane`` + DBSCAN region growing).
"""

from __future__ import annotations

import html
import logging
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from toolkit.errors import InputError
from toolkit.evaluation.figures import close, new_figure, save_figure
from toolkit.evaluation.stats import fixed
from toolkit.geometry.plane import fit_plane_pca
from toolkit.io.atomic import write_json_atomic, write_text_atomic

log = logging.getLogger(__name__)

TABLE_COLUMNS = ("feature", "mu_ref_m", "sigma_ref_m", "mu_sys_m", "sigma_sys_m", "n_ref", "n_sys", "distance_m")
MIN_POINTS = 3
#: default of the features YAML's ``min_system_points``: a feature hit by fewer system points
#: than this is flagged in every table (its σ_sys is not a trustworthy precision figure)
MIN_SYSTEM_POINTS = 100
_STEM_CHARS = 60  # file-name part taken from a feature name (the rest is a hash: names may be long)


@dataclass
class PlanarFeature:
    """A region of the reference frame holding one planar surface.

    Exactly one of ``box`` ([xmin, ymin, zmin, xmax, ymax, zmax]), ``center`` + ``radius`` or
    ``support`` (reference points of an automatically found plane, with ``radius`` as the
    neighbourhood) defines it.
    """

    name: str
    box: np.ndarray | None = None
    center: np.ndarray | None = None
    radius: float | None = None
    support: np.ndarray | None = field(default=None, repr=False)
    sensor: np.ndarray | None = None

    def contains(self, xyz: np.ndarray) -> np.ndarray:
        """Boolean mask of the points of `xyz` (N,3) inside the feature's region."""
        xyz = np.asarray(xyz, dtype=float)
        if self.box is not None:
            lo, hi = self.box[:3], self.box[3:]
            return np.all((xyz >= lo) & (xyz <= hi), axis=1)
        if self.support is not None:
            d, _ = cKDTree(self.support).query(xyz, distance_upper_bound=self.radius, workers=-1)
            return np.isfinite(d)
        return np.einsum("ij,ij->i", xyz - self.center, xyz - self.center) <= self.radius**2


def features_from_config(config: dict, source: str = "features") -> tuple[list[PlanarFeature], np.ndarray | None]:
    """Parse the planar-features mapping (DESIGN.md §4) -> (features, top-level sensor or None).

    Raises :class:`InputError` naming `source` and the offending entry.
    """
    if not isinstance(config, dict) or not isinstance(config.get("features"), list) or not config["features"]:
        raise InputError(f"{source}: expected a mapping with a non-empty 'features' list")
    sensor = _vec(config.get("sensor"), 3, f"{source}: sensor") if config.get("sensor") is not None else None
    out: list[PlanarFeature] = []
    names: set[str] = set()
    for i, f in enumerate(config["features"]):
        where = f"{source}: features[{i}]"
        if not isinstance(f, dict) or "name" not in f:
            raise InputError(f"{where}: each feature needs a 'name'")
        name = str(f["name"])
        if name in names or name == "cumulative":
            raise InputError(f"{where}: duplicate or reserved feature name {name!r}")
        names.add(name)
        fs = _vec(f["sensor"], 3, f"{where}.sensor") if f.get("sensor") is not None else None
        if "box" in f:
            box = _vec(f["box"], 6, f"{where}.box")
            if np.any(box[3:] < box[:3]):
                raise InputError(f"{where}.box: max below min in {box.tolist()}")
            out.append(PlanarFeature(name, box=box, sensor=fs))
        elif "center" in f and "radius" in f:
            r = f["radius"]
            if not isinstance(r, (int, float)) or r <= 0:
                raise InputError(f"{where}.radius: expected a positive number, got {r!r}")
            out.append(PlanarFeature(name, center=_vec(f["center"], 3, f"{where}.center"), radius=float(r),
                                     sensor=fs))
        else:
            raise InputError(f"{where}: give either 'box' or 'center' and 'radius'")
    return out, sensor


def min_points_from_config(config: dict, source: str = "features") -> int:
    """The YAML's top-level ``min_system_points`` (default :data:`MIN_SYSTEM_POINTS`): the
    threshold under which a feature is flagged as having too few system points."""
    v = config.get("min_system_points", MIN_SYSTEM_POINTS) if isinstance(config, dict) else MIN_SYSTEM_POINTS
    if isinstance(v, bool) or not isinstance(v, int) or v < 0:
        raise InputError(f"{source}: min_system_points must be a non-negative integer, got {v!r}")
    return int(v)


@dataclass
class FeatureFit:
    """One row of Table 1 plus the arrays behind it (distances, points, plane)."""

    name: str
    plane: np.ndarray  # [a b c d], unit normal towards the sensor
    mu_ref: float
    sigma_ref: float
    mu_sys: float
    sigma_sys: float
    n_ref: int
    n_sys: int
    distance: float  # sensor to the system points' centroid (NaN without a sensor)
    eigenvalues: np.ndarray
    ref_xyz: np.ndarray = field(repr=False)
    sys_xyz: np.ndarray = field(repr=False)
    ref_dist: np.ndarray = field(repr=False)
    sys_dist: np.ndarray = field(repr=False)


@dataclass
class PlanesResult:
    """Table 1: per-feature fits and the cumulative row after density resampling."""

    features: list[FeatureFit]
    cumulative: dict
    spacing_ref_m: float
    spacing_sys_m: float
    min_system_points: int = MIN_SYSTEM_POINTS

    def few_points(self, n_sys: int) -> bool:
        """True when a feature has fewer system points than the flag threshold."""
        return n_sys < self.min_system_points

    def rows(self) -> list[dict]:
        """Table rows (metres) in :data:`TABLE_COLUMNS` order plus ``few_points``, the cumulative
        row last."""
        rows = [{"feature": f.name, "mu_ref_m": f.mu_ref, "sigma_ref_m": f.sigma_ref, "mu_sys_m": f.mu_sys,
                 "sigma_sys_m": f.sigma_sys, "n_ref": f.n_ref, "n_sys": f.n_sys, "distance_m": f.distance,
                 "few_points": self.few_points(f.n_sys)} for f in self.features]
        rows.append({"feature": "cumulative", **self.cumulative, "few_points": False})
        return rows

    def note(self) -> str:
        """What a reader needs beside the table: how the cumulative row was made, what is flagged."""
        text = ("cumulative: every feature resampled to one point per in-plane grid cell "
                f"({_len(self.spacing_ref_m, 'mm')} for the reference, {_len(self.spacing_sys_m, 'mm')} for the "
                "system: the sparsest feature's mean spacing), then pooled, so far features weigh as much as "
                "near ones; its n are the resampled counts, not the sum of the rows.")
        few = [f.name for f in self.features if self.few_points(f.n_sys)]
        if few:
            text += (f" * fewer than {self.min_system_points} system points (min_system_points): "
                     + ", ".join(few) + ".")
        return text

    def to_csv(self) -> str:
        """``table.csv`` text (full precision; NaN written as empty; the flags are in planes.json)."""
        lines = [",".join(TABLE_COLUMNS)]
        for r in self.rows():
            lines.append(",".join(_csv_cell(r[c]) for c in TABLE_COLUMNS))
        return "\n".join(lines) + "\n"

    def to_markdown(self) -> str:
        """Table 1 as Markdown (mm / cm / m as in the paper); names escaped."""
        head = ["Planar feature", "μ_ref", "σ_ref", "μ_sys", "σ_sys", "n_ref", "n_sys", "Distance to observation"]
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for r in self.rows():
            lines.append("| " + " | ".join(_md_escape(c) for c in _pretty(r)) + " |")
        lines += ["", _md_escape(self.note())]
        return "\n".join(lines) + "\n"

    def to_latex(self) -> str:
        """Table 1 as a LaTeX tabular; names escaped."""
        head = [r"Planar feature", r"$\mu_{ref}$", r"$\sigma_{ref}$", r"$\mu_{sys}$", r"$\sigma_{sys}$",
                r"$n_{ref}$", r"$n_{sys}$", r"Distance"]
        lines = [r"\begin{tabular}{lrrrrrrr}", r"\hline", " & ".join(head) + r" \\", r"\hline"]
        for r in self.rows():
            lines.append(" & ".join(_latex_escape(c) for c in _pretty(r)) + r" \\")
        lines += [r"\hline", r"\multicolumn{8}{p{0.9\linewidth}}{\footnotesize " + _latex_escape(self.note())
                  + r"} \\", r"\end{tabular}"]
        return "\n".join(lines) + "\n"

    def to_html(self) -> str:
        """Table 1 as an HTML table fragment."""
        head = ["Planar feature", "μ<sub>ref</sub>", "σ<sub>ref</sub>", "μ<sub>sys</sub>", "σ<sub>sys</sub>",
                "n<sub>ref</sub>", "n<sub>sys</sub>", "Distance to observation"]
        lines = ['<table class="planes">', "<thead><tr>" + "".join(f"<th>{h}</th>" for h in head) + "</tr></thead>",
                 "<tbody>"]
        for r in self.rows():
            lines.append("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in _pretty(r)) + "</tr>")
        lines += ["</tbody>", f"<caption>{html.escape(self.note())}</caption>", "</table>"]
        return "\n".join(lines) + "\n"

    def summary(self) -> dict:
        """``planes.json``: the rows plus each feature's plane and eigenvalues."""
        return {"rows": self.rows(), "spacing_ref_m": self.spacing_ref_m, "spacing_sys_m": self.spacing_sys_m,
                "min_system_points": self.min_system_points, "note": self.note(),
                "planes": {f.name: {"plane": f.plane, "eigenvalues": f.eigenvalues} for f in self.features}}

    def save(self, outdir: str | os.PathLike) -> dict[str, Path]:
        """Write ``table.csv/.md/.tex/.html``, ``planes.json`` and ``feature_<name>.png/.svg``."""
        out = Path(outdir)
        out.mkdir(parents=True, exist_ok=True)
        paths = {"csv": out / "table.csv", "md": out / "table.md", "tex": out / "table.tex",
                 "html": out / "table.html", "json": out / "planes.json"}
        write_text_atomic(paths["csv"], self.to_csv())
        write_text_atomic(paths["md"], self.to_markdown())
        write_text_atomic(paths["tex"], self.to_latex())
        write_text_atomic(paths["html"], self.to_html())
        write_json_atomic(paths["json"], self.summary())
        for f in self.features:
            fig = feature_figure(f)
            stem = feature_stem(f.name)
            paths[f"fig_{f.name}"], _ = save_figure(fig, out, stem)
            close(fig)
        return paths


def evaluate_planes(
    reference: np.ndarray,
    cloud: np.ndarray,
    features: Sequence[PlanarFeature],
    sensor: np.ndarray | None = None,
    spacing_m: float | None = None,
    min_system_points: int = MIN_SYSTEM_POINTS,
) -> PlanesResult:
    """Table 1 for `features`: PCA plane on the `reference` points (N,3), distances of the
    reference and of the system `cloud` (M,3) points to it, and the cumulative row.

    `spacing_m` is the common in-plane grid of the cumulative resampling; by default the
    coarsest mean point spacing over the features (per cloud), so every feature is thinned to
    the density of the sparsest one. Features with fewer than `min_system_points` system
    points are flagged (``few_points``) in every table.
    """
    reference = np.asarray(reference, dtype=float)
    cloud = np.asarray(cloud, dtype=float)
    centroid = cloud.mean(axis=0) if cloud.size else np.zeros(3)
    return fit_features([reference[f.contains(reference)] for f in features], [cloud[f.contains(cloud)] for f in features],
                        features, centroid, sensor, spacing_m, min_system_points)


def select_feature_points(sources: Sequence, features: Sequence[PlanarFeature],
                          chunk_points: int | None = None) -> tuple[list[np.ndarray], np.ndarray, list[int]]:
    """Each feature's points of the clouds `sources` (files or (N,3) arrays, in order), the
    clouds' centroid and their point counts (one per source), streamed chunk by chunk (`toolkit.io.streaming.iter_xyz`): only the
    features' points are held, so a cloud larger than memory can be evaluated, and the points
    come out in file order, as the in-memory selection gives them (issue 20)."""
    from toolkit.io.streaming import CHUNK_POINTS, iter_xyz

    picked: list[list[np.ndarray]] = [[] for _ in features]
    total, counts = np.zeros(3), []
    for src in sources:
        chunks = [np.asarray(src, dtype=float)] if isinstance(src, np.ndarray) else \
            iter_xyz(src, chunk_points or CHUNK_POINTS)
        counts.append(0)
        for P in chunks:
            P = P[np.isfinite(P).all(axis=1)] if isinstance(src, np.ndarray) else P
            total += P.sum(axis=0)
            counts[-1] += len(P)
            for k, feat in enumerate(features):
                picked[k].append(P[feat.contains(P)])
    sel = [np.concatenate(parts) if parts else np.empty((0, 3)) for parts in picked]
    n = sum(counts)
    return sel, (total / n if n else np.zeros(3)), counts


def fit_features(ref_points: Sequence[np.ndarray], sys_points: Sequence[np.ndarray], features: Sequence[PlanarFeature],
                 centroid: np.ndarray, sensor: np.ndarray | None = None, spacing_m: float | None = None,
                 min_system_points: int = MIN_SYSTEM_POINTS) -> PlanesResult:
    """Table 1 from each feature's selected reference and system points (see
    :func:`evaluate_planes`); `centroid` of the system cloud orients a plane whose feature has
    no sensor position."""
    g_sensor = None if sensor is None else np.asarray(sensor, dtype=float).reshape(3)
    fits: list[FeatureFit] = []
    for feat, ref, sys_ in zip(features, ref_points, sys_points, strict=True):
        if ref.shape[0] < MIN_POINTS:
            raise InputError(f"feature {feat.name!r}: only {ref.shape[0]} reference points inside its region")
        if sys_.shape[0] == 0:
            log.warning("feature %r: no system points inside its region", feat.name)
        s = feat.sensor if feat.sensor is not None else g_sensor
        n, d, w = fit_plane_pca(ref)
        toward = s if s is not None else centroid
        if n @ toward + d < 0:
            n, d = -n, -d
        plane = np.append(n, d)
        rd = ref @ n + d
        sd = sys_ @ n + d
        dist = float(np.linalg.norm(sys_.mean(axis=0) - s)) if (s is not None and sys_.size) else math.nan
        fits.append(FeatureFit(feat.name, plane, float(rd.mean()), float(rd.std()), _mean(sd), _std(sd),
                               int(ref.shape[0]), int(sys_.shape[0]), dist, w, ref, sys_, rd, sd))
    cumulative, sp_ref, sp_sys = _cumulative(fits, spacing_m)
    return PlanesResult(fits, cumulative, sp_ref, sp_sys, int(min_system_points))


def mean_spacing(points: np.ndarray, plane: np.ndarray) -> float:
    """Mean in-plane point spacing sqrt(area / n), area of the 2-D convex hull on the plane."""
    from scipy.spatial import ConvexHull, QhullError

    if points.shape[0] < 3:
        return math.nan
    uv = plane_coordinates(points, plane)
    try:
        area = ConvexHull(uv).volume
    except QhullError:
        return math.nan
    return math.sqrt(area / points.shape[0])


def plane_coordinates(points: np.ndarray, plane: np.ndarray) -> np.ndarray:
    """In-plane coordinates (N,2) of points along an orthonormal basis of the plane."""
    n = np.asarray(plane[:3], dtype=float)
    a = np.eye(3)[int(np.argmin(np.abs(n)))]
    u = np.cross(n, a)
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    return np.column_stack([points @ u, points @ v])


def grid_resample(points: np.ndarray, plane: np.ndarray, spacing: float) -> np.ndarray:
    """Indices keeping one point (the first in input order) per in-plane grid cell of `spacing`."""
    if points.shape[0] == 0:
        return np.zeros(0, dtype=int)
    cells = np.floor(plane_coordinates(points, plane) / spacing).astype(np.int64)
    _, first = np.unique(cells, axis=0, return_index=True)
    return np.sort(first)


def _cumulative(fits: list[FeatureFit], spacing: float | None) -> tuple[dict, float, float]:
    def common(kind: str) -> float:
        if spacing is not None:
            return float(spacing)
        vals = [mean_spacing(getattr(f, f"{kind}_xyz"), f.plane) for f in fits]
        vals = [v for v in vals if np.isfinite(v)]
        return max(vals) if vals else math.nan

    sp_ref, sp_sys = common("ref"), common("sys")
    pooled = {}
    for kind, sp in (("ref", sp_ref), ("sys", sp_sys)):
        parts = []
        for f in fits:
            d = getattr(f, f"{kind}_dist")
            if np.isfinite(sp) and d.size:
                d = d[grid_resample(getattr(f, f"{kind}_xyz"), f.plane, sp)]
            parts.append(d)
        pooled[kind] = np.concatenate(parts) if parts else np.zeros(0)
    row = {"mu_ref_m": _mean(pooled["ref"]), "sigma_ref_m": _std(pooled["ref"]),
           "mu_sys_m": _mean(pooled["sys"]), "sigma_sys_m": _std(pooled["sys"]),
           "n_ref": int(pooled["ref"].size), "n_sys": int(pooled["sys"].size), "distance_m": math.nan}
    return row, sp_ref, sp_sys


def detect_planar_features(
    reference: np.ndarray,
    distance_threshold: float = 0.02,
    min_points: int = 500,
    max_planes: int = 10,
    voxel: float | None = 0.05,
    cluster_eps: float | None = None,
    seed: int = 0,
) -> list[PlanarFeature]:
    """Automatic mode: planar features of the reference by Open3D RANSAC ``segment_plane``,
    each plane's inliers split into connected regions by DBSCAN (region growing).

    Planes are extracted one after another from the (voxel-downsampled) reference, the largest
    first; each connected region of at least `min_points` becomes a feature named P1, P2, …,
    whose region is the neighbourhood (``cluster_eps``, default 3 × voxel) of its points.
    """
    import open3d as o3d

    o3d.utility.random.seed(seed)
    pts = np.asarray(reference, dtype=float)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    if voxel:
        pcd = pcd.voxel_down_sample(voxel)
    eps = cluster_eps if cluster_eps is not None else 3.0 * (voxel or distance_threshold)
    rest = pcd
    found: list[PlanarFeature] = []
    for _ in range(max_planes * 3):
        if len(rest.points) < max(min_points, 3) or len(found) >= max_planes:
            break
        _, inliers = rest.segment_plane(distance_threshold=distance_threshold, ransac_n=3, num_iterations=1000)
        if len(inliers) < min_points:
            break
        plane_pcd = rest.select_by_index(inliers)
        rest = rest.select_by_index(inliers, invert=True)
        labels = np.asarray(plane_pcd.cluster_dbscan(eps=eps, min_points=3))
        P = np.asarray(plane_pcd.points)
        if labels.size == 0 or labels.max() < 0:
            continue
        counts = np.bincount(labels[labels >= 0])
        for lab in np.argsort(counts)[::-1]:
            if counts[lab] < min_points or len(found) >= max_planes:
                break
            found.append(PlanarFeature(f"P{len(found) + 1}", support=P[labels == lab], radius=eps))
    log.info("automatic planes: %d features", len(found))
    return found


def feature_stem(name: str) -> str:
    """File stem ``feature_<name>`` safe on every file system: other characters become ``_``,
    and a long name is cut and completed by a hash, so two names never share a file."""
    import hashlib

    safe = "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in name)
    if len(safe) > _STEM_CHARS:
        safe = safe[:_STEM_CHARS] + "-" + hashlib.sha1(name.encode("utf-8")).hexdigest()[:10]
    return "feature_" + safe


def short_name(name: str, limit: int = 40) -> str:
    """A feature name cut to `limit` characters for figure titles (the tables carry it whole)."""
    return name if len(name) <= limit else name[: limit - 1] + "…"


def feature_figure(f: FeatureFit):
    """Fig. 4-like view: reference in grey, the system's points coloured by distance to the plane."""
    fig = new_figure(7.0, 5.0)
    ax = fig.add_subplot()
    uv_r = plane_coordinates(f.ref_xyz, f.plane)
    ax.scatter(uv_r[:, 0], uv_r[:, 1], s=1, c="0.75", lw=0, label="reference")
    if f.sys_xyz.shape[0]:
        uv_s = plane_coordinates(f.sys_xyz, f.plane)
        lim = float(np.percentile(np.abs(f.sys_dist), 98)) or 1e-3
        sc = ax.scatter(uv_s[:, 0], uv_s[:, 1], s=3, c=f.sys_dist, cmap="jet", vmin=-lim, vmax=lim, lw=0)
        fig.colorbar(sc, ax=ax, label="distance to plane [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("u [m]")
    ax.set_ylabel("v [m]")
    ax.set_title(f"feature {short_name(f.name)}: μ_sys={f.mu_sys * 100:.2f} cm, σ_sys={f.sigma_sys * 100:.2f} cm, "
                 f"n={f.n_sys}")
    return fig


def _mean(a: np.ndarray) -> float:
    return float(a.mean()) if a.size else math.nan


def _std(a: np.ndarray) -> float:
    return float(a.std()) if a.size else math.nan


def _vec(v, n: int, where: str) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise InputError(f"{where}: expected {n} numbers, got {v!r}") from None
    if a.size != n or not np.all(np.isfinite(a)):
        raise InputError(f"{where}: expected {n} finite numbers, got {v!r}")
    return a


def _csv_cell(v) -> str:
    if isinstance(v, float):
        return "" if math.isnan(v) else repr(v)
    return str(v)


def _len(v: float, unit: str) -> str:
    if not np.isfinite(v):
        return "—"
    scale = {"mm": 1e3, "cm": 1e2, "m": 1.0}[unit]
    return f"{fixed(v * scale, 1)} {unit}"


_MD_SPECIAL = str.maketrans({c: "\\" + c for c in "\\`*_[]<>#|&"})
_LATEX_SPECIAL = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_",
                  "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}",
                  "<": r"\textless{}", ">": r"\textgreater{}", "—": "--"}


def _md_escape(text: str) -> str:
    """Markdown with every character that could start markup (or raw HTML) backslash-escaped."""
    return text.replace("\n", " ").translate(_MD_SPECIAL)


def _latex_escape(text: str) -> str:
    """LaTeX text with its special characters spelt as commands."""
    return "".join(_LATEX_SPECIAL.get(ch, ch) for ch in text.replace("\n", " "))


def _pretty(r: dict) -> list[str]:
    flag = " *" if r.get("few_points") else ""
    return [str(r["feature"]) + flag, _len(r["mu_ref_m"], "mm"), _len(r["sigma_ref_m"], "mm"), _len(r["mu_sys_m"], "cm"),
            _len(r["sigma_sys_m"], "cm"), str(r["n_ref"]), str(r["n_sys"]),
            "—" if not np.isfinite(r["distance_m"]) else f"{r['distance_m']:.0f} m"]
