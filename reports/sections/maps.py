"""Map comparison section (paper Figs. 9–12 and 14–18): renders and cloud-to-cloud statistics.

Artefacts: the mapping stage's ``map.ply`` files (a folder whose path names ``vlp`` holds the
VLP-16 map, any other the Livox rig's map) and the evaluation's ``c2c.json`` +
``distances.parquet`` (one distance per compared point, in order) with the compared cloud
named in ``c2c.json`` (``compared``) or saved beside it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from reports import figures as F
from reports import html as H
from reports.paper import CLAIMS
from reports.render3d import Layer, render_cloud
from reports.sections import Context, Section, read_json, stage_figures


def _is_vlp(path: Path) -> bool:
    return "vlp" in path.as_posix().lower()


def _read_xyz(path: Path) -> np.ndarray:
    from toolkit.io.clouds import read_cloud

    return read_cloud(path).xyz


def _render(ctx: Context, sec: Section, layers, stem: str, view: str, caption: str, **kw) -> str:
    r = render_cloud(layers, ctx.fig(stem), view=view, max_points=ctx.max_render_points, **kw)
    sec.figures.append(r.path)
    sec.notes.append(f"{stem}: {r.backend}, {r.n_points} points")
    return ctx.figure(r.path, f"{caption} [{r.n_points:,} points drawn, {r.backend}]")


def _stats_rows(s: dict) -> list[tuple[str, object]]:
    rows = [(k, H.cm(s.get(k), 2)) for k in ("mean", "std", "median", "rms", "max") if k in s]
    rows.insert(0, ("compared points", s.get("count")))
    for k, v in (s.get("percentiles") or {}).items():
        rows.append((f"percentile {k}", H.cm(v, 2)))
    for k, v in (s.get("share_below") or s.get("below") or {}).items():
        try:
            rows.append((f"share below {float(k) * 100:g} cm", f"{float(v) * 100:.1f} %"))
        except (TypeError, ValueError):
            continue
    return rows


def _compared_cloud(ctx: Context, c2c_path: Path, s: dict) -> Path | None:
    for key in ("compared", "compared_path", "cloud"):
        v = s.get(key)
        if isinstance(v, str):
            for base in (c2c_path.parent, ctx.run_dir, Path.cwd()):
                q = Path(v) if Path(v).is_absolute() else base / v
                if q.is_file():
                    return q
    return None


def _distance_cloud(folder: Path):
    """(xyz, distance, path) of a cloud with a ``distance`` field saved beside c2c.json."""
    from toolkit.io.clouds import read_cloud

    for p in sorted(folder.iterdir()):
        if p.suffix.lower() in (".ply", ".las", ".laz", ".pcd"):
            c = read_cloud(p)
            if "distance" in c.fields:
                return c.xyz, np.asarray(c.fields["distance"], dtype=float), p
    return None


def ceiling_mask(z: np.ndarray, slab_m: float = 0.5, min_share: float = 0.05) -> np.ndarray:
    """True for points below an indoor ceiling: when the top `slab_m` of the cloud holds at least
    `min_share` of its points (a ceiling) and the cloud is much taller than the slab, those points
    are dropped from top views; flat clouds and clouds without a ceiling are kept whole."""
    z = np.asarray(z, dtype=float)
    if z.size == 0:
        return np.ones(0, dtype=bool)
    bottom, top = np.nanpercentile(z, [0.5, 99.5])
    slab = z > top - slab_m
    if top - bottom < 4 * slab_m or not min_share <= slab.mean() <= 0.6:  # flat, or no ceiling slab
        return np.ones(z.size, dtype=bool)
    return ~slab & (z < top)


def _c2c(ctx: Context, path: Path, sec: Section, idx: int) -> str:
    import pandas as pd

    s = read_json(path)
    sec.artefacts.append(path)
    parts = [f"<h3>Cloud-to-cloud distances — {H.esc(ctx.rel(path))}</h3>"]
    ref, cmp_ = s.get("reference"), s.get("compared")
    if isinstance(ref, str) or isinstance(cmp_, str):
        parts.append(H.note(f"compared: {cmp_ or '?'}; reference: {ref or '?'}"))
    parts.append(H.kv_table(_stats_rows(s), caption="Nearest-neighbour distances (this run)"))
    dist_path = path.parent / "distances.parquet"
    d = None
    stage_hist = any("hist" in p.name for p in path.parent.glob("*.png"))
    if dist_path.is_file():
        sec.artefacts.append(dist_path)
        d = pd.read_parquet(dist_path, columns=["distance"])["distance"].to_numpy(dtype=float)
        fin = d[np.isfinite(d)]
        if fin.size:
            below = float(np.mean(np.abs(fin) < 0.10))
            parts.append(H.note(f"This run: {below * 100:.1f} % of {fin.size:,} distances are below 10 cm."))
            if not stage_hist:  # the evaluation saved none: draw it from the saved distances
                hi = float(np.percentile(np.abs(fin), 99.5))
                f = F.histogram(fin, ctx.fig(f"c2c_hist_{idx}"), "distance to reference (cm)",
                                "Distances to the reference cloud (Fig. 12/18-like)", scale=100.0,
                                value_range=(min(0.0, float(fin.min()) * 100), max(hi * 100, 12.0)),
                                marks=(10.0,), unit="cm")
                sec.figures.append(f)
                parts.append(ctx.figure(f, "Histogram of distances (from distances.parquet)"))
    parts.append(H.reference(CLAIMS["c2c"]))
    xyz = None
    exported = _distance_cloud(path.parent)
    if exported is not None:  # the evaluation's export: compared points with a distance field
        xyz, d, cloud = exported[0], exported[1], exported[2]
    else:
        cloud = _compared_cloud(ctx, path, s)
        if cloud is not None and d is not None:
            xyz = _read_xyz(cloud)
    if xyz is not None and d is not None and len(xyz) == len(d):
        sec.artefacts.append(cloud)
        keep = ceiling_mask(xyz[:, 2])
        cut = int((~keep).sum())
        parts.append(_render(ctx, sec, [Layer(xyz[keep], np.abs(d[keep]))], f"c2c_render_{idx}", "top",
                             "Compared cloud coloured by distance to the reference (Figs. 11/16-like)"
                             + (f"; {cut:,} ceiling points removed" if cut else ""),
                             scalar_label="distance (m)", cmap="jet",
                             clim=(0.0, float(np.nanpercentile(np.abs(d), 98)))))
    parts.append(stage_figures(ctx, path.parent, sec))
    return "".join(parts)


def build(ctx: Context) -> Section | None:
    maps = ctx.find(name="map.ply")
    c2cs = ctx.find(name="c2c.json")
    if not maps and not c2cs:
        return None
    sec = Section("maps", "", "")
    parts = []
    livox = [p for p in maps if not _is_vlp(p)]
    vlp = [p for p in maps if _is_vlp(p)]
    if livox or vlp:
        parts.append("<h3>Maps</h3>")
        clouds = {}
        for p in livox[:1] + vlp[:1]:
            clouds[p] = _read_xyz(p)
            sec.artefacts.append(p)
        layers = []
        if livox:
            layers.append(Layer(clouds[livox[0]], color="#1f5fbf", label="Livox + mirror"))
        if vlp:
            layers.append(Layer(clouds[vlp[0]], color="#d62728", label="VLP-16"))
        if len(layers) == 2:
            parts.append(_render(ctx, sec, layers, "maps_overlay_iso", "iso",
                                 "Livox + mirror (blue) and VLP-16 (red) maps (Fig. 9-like)"))
            top = [Layer(ly.xyz[ceiling_mask(ly.xyz[:, 2])], color=ly.color, label=ly.label) for ly in layers]
            cut = sum(len(a.xyz) - len(b.xyz) for a, b in zip(layers, top, strict=True))
            parts.append(_render(ctx, sec, top[::-1], "maps_overlay_top", "top",
                                 "Top-down view (Fig. 10-like)"
                                 + (f"; {cut:,} ceiling points removed" if cut else "")))
        for p, label, fig in ((livox[0] if livox else None, "Livox + mirror", "Fig. 14"),
                              (vlp[0] if vlp else None, "VLP-16", "Fig. 15")):
            if p is None:
                continue
            xyz = clouds[p]
            parts.append(_render(ctx, sec, [Layer(xyz, xyz[:, 2])], f"map_side_{'vlp' if _is_vlp(p) else 'livox'}",
                                 "side", f"Side view of the {label} map coloured by height ({fig}-like; "
                                 f"{ctx.rel(p)}, {len(xyz):,} points)", scalar_label="z (m)"))
    for i, c in enumerate(c2cs):
        parts.append(_c2c(ctx, c, sec, i))
    sec.html = "".join(parts)
    return sec
