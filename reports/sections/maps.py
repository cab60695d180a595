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
from reports.view3d import CloudTrace, view_html


def _is_vlp(path: Path) -> bool:
    return "vlp" in path.as_posix().lower()


def _read_xyz(path: Path) -> np.ndarray:
    from toolkit.io.clouds import read_cloud

    return read_cloud(path).xyz


def _render(ctx: Context, sec: Section, layers, stem: str, view: str, caption: str, **kw) -> str:
    r = render_cloud(layers, ctx.fig(stem), view=view, max_points=ctx.max_render_points, **kw)
    if r.backend != "pyvista":
        caption += " (drawn with matplotlib: PyVista's off-screen rendering was unavailable)"
    sec.figures.append(r.path)
    sec.notes.append(f"{stem}: {r.backend}, {r.n_points} points")
    return ctx.figure(r.path, f"{caption} [{r.n_points:,} points drawn]")


STAT_KEYS = ("mean", "std", "median", "rms", "max")


def _within(s: dict) -> dict | None:
    """c2c.json's ``within_max``: the statistics of the points within the cap (the capped ones
    excluded), as toolkit.evaluation.c2c's summary writes them; the report computes none itself."""
    w = s.get("within_max")
    return w if isinstance(w, dict) else None


def _stats_rows(s: dict) -> list[tuple[str, object]]:
    """Rows of the c2c.json statistics: counts and the cap first, then the statistics within
    the cap (when c2c.json has them) and those over all points, capped ones at the cap."""
    n = s.get("count")
    cap = s.get("max_distance")
    beyond = s.get("n_beyond_max")
    rows: list[tuple[str, object]] = [("compared points", n)]
    if isinstance(cap, int | float):
        rows.append(("search cap (max distance)", H.cm(cap, 1)))
    if isinstance(beyond, int):
        share = s.get("share_beyond_max")  # over the points with a distance (c2c.json's own)
        if not isinstance(share, int | float):
            share = beyond / n if isinstance(n, int) and n else float("nan")
        rows.append(("points beyond the cap (no reference point within it)", f"{beyond:,} ({H.pct(share, 2)})"))
    if s.get("n_undefined"):
        rows.append(("points without a distance (undefined)", s["n_undefined"]))
    within = _within(s)
    if within is not None:
        rows.append(("— within the cap —", f"{within.get('count', '–')} points"))
        rows += [(f"{k} (within the cap)", H.cm(within.get(k), 2)) for k in STAT_KEYS if k in within]
        for k, v in (within.get("percentiles") or {}).items():
            rows.append((f"percentile {k} (within the cap)", H.cm(v, 2)))
    tag = " (all points, capped ones counted at the cap)" if beyond else ""
    at_cap = isinstance(cap, int | float)
    for k in STAT_KEYS:
        if k in s:
            v = s.get(k)
            rows.append((f"{k}{tag}", H.cm(v, 2) + (" = the cap" if at_cap and beyond and v == cap else "")))
    for k, v in (s.get("percentiles") or {}).items():
        rows.append((f"percentile {k}{tag}", H.cm(v, 2) + (" = the cap" if at_cap and beyond and v == cap else "")))
    for k, v in (s.get("share_below") or s.get("below") or {}).items():
        try:
            rows.append((f"share below {float(k) * 100:g} cm", H.pct(float(v))))
        except (TypeError, ValueError):
            continue
    return rows


#: what a reference cloud is, by its kind: section title words and the paper's statement to set beside
REFERENCE_KINDS = {
    "VLP-16 map": ("the VLP-16 map", "c2c"),
    "TLS": ("the TLS reference cloud", None),
    "ALS": ("the ALS cloud", "dem"),
    "map": ("another map", None),
}
UNRECORDED_KIND = ("a reference of unrecorded kind", None)
NO_PAPER_VALUE = {
    "TLS": "The paper compares the rig with the TLS through planar features (Table 1), not by cloud-to-cloud "
           "distances: no paper value to set beside these numbers.",
}


def reference_kind(path: Path | None) -> str:
    """Kind of a reference cloud, from the reference file and its dataset manifest
    (``calibration`` ground truth: TLS; a VLP-16 map; ALS); ``unknown`` when nothing says."""
    if path is None:
        return "unknown"
    from reports.provenance import manifest_above, read_manifest

    name, where = path.name.lower(), path.as_posix().lower()
    m = manifest_above(path)
    kind = (read_manifest(m) or {}).get("kind") if m is not None else None
    if "vlp" in name or ("vlp" in where and name == "map.ply"):
        return "VLP-16 map"
    if kind == "calibration" or name.startswith("gt.") or "tls" in name:
        return "TLS"
    if "als" in name or kind == "dem":
        return "ALS"
    if name == "map.ply":
        return "map"
    return "unknown"


def c2c_inputs(ctx: Context, path: Path, s: dict) -> dict[str, Path]:
    """{"compared", "reference"} paths of a C2C result: its stage.json, else c2c.json's keys."""
    out = {k: v for k, v in ctx.stage_inputs(path.parent).items() if k in ("compared", "reference")}
    for key in ("compared", "reference"):
        if key in out:
            continue
        v = s.get(key) or (s.get("config") or {}).get(key)
        if isinstance(v, str):
            q = Path(v)
            out[key] = q if q.is_absolute() else (path.parent / q)
    return out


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


def _c2c_histogram(ctx: Context, sec: Section, d: np.ndarray, s: dict, idx: int, kind_words: str) -> str:
    """Fig. 12/18-like histogram of the saved distances below the cap, the cap marked; the
    capped points are not drawn as a spike at the cap but counted in the caption."""
    cap = s.get("max_distance")
    beyond = int(s.get("n_beyond_max") or 0)
    fin = d[np.isfinite(d)]
    if isinstance(cap, int | float) and beyond:
        fin = fin[np.abs(fin) < cap]  # the capped ones sit exactly at the cap (c2c.json counts them)
    if not fin.size:
        return ""
    hi = float(np.percentile(np.abs(fin), 99.5)) * 100
    top = max(hi, 12.0)
    if isinstance(cap, int | float):
        top = max(top, cap * 100 * 1.02) if beyond else top
    marks = (10.0,) + ((cap * 100,) if isinstance(cap, int | float) else ())
    labels = ("10 cm",) + ((f"cap {cap * 100:g} cm: {beyond:,} beyond, not drawn",) if isinstance(cap, int | float)
                           else ())
    f = F.histogram(fin, ctx.fig(f"c2c_hist_{idx}"), "distance to the reference (cm)",
                    f"Distances to {kind_words} (Fig. 12/18-like)", scale=100.0,
                    value_range=(min(0.0, float(fin.min()) * 100), top), marks=marks, unit="cm",
                    mark_labels=labels)
    sec.figures.append(f)
    cap_text = (f"; the dashed line at {cap * 100:g} cm is the search cap: {beyond:,} points had no reference "
                f"point within it and are not drawn" if isinstance(cap, int | float) else "")
    return ctx.figure(f, f"Histogram of {fin.size:,} distances below the cap (from distances.parquet), "
                         f"10 cm marked{cap_text}")


def _c2c(ctx: Context, path: Path, sec: Section, idx: int) -> tuple[str, str]:
    """HTML of one C2C result and the kind of its reference."""
    import pandas as pd

    s = read_json(path)
    sec.artefacts.append(path)
    inputs = c2c_inputs(ctx, path, s)
    sec.inputs += list(inputs.values())
    kind = reference_kind(inputs.get("reference"))
    words, claim = REFERENCE_KINDS.get(kind, UNRECORDED_KIND)
    parts = [f"<h3>Cloud-to-cloud distances to {H.esc(words)} — {H.esc(ctx.rel(path))}</h3>"]
    parts.append(H.note(f"compared: {inputs.get('compared', 'not recorded')}; reference ({kind}): "
                        f"{inputs.get('reference', 'not recorded')}"))
    beyond = s.get("n_beyond_max")
    if beyond and _within(s) is None:
        parts.append(H.warning(
            f"{beyond:,} points lie beyond the {H.cm(s.get('max_distance'), 0)} cap and are counted AT the cap in "
            "the mean, std, rms, max and percentiles below; c2c.json holds no statistics of the points within "
            "the cap alone."))
    for w in s.get("warnings") or []:  # e.g. clouds that do not overlap (toolkit.stages.c2c)
        parts.append(H.warning(str(w)))
    parts.append(H.kv_table(_stats_rows(s), caption=f"Nearest-neighbour distances ({ctx.this_run})"))
    dist_path = path.parent / "distances.parquet"
    d = None
    if dist_path.is_file():
        sec.artefacts.append(dist_path)
        d = pd.read_parquet(dist_path, columns=["distance"])["distance"].to_numpy(dtype=float)
        parts.append(_c2c_histogram(ctx, sec, d, s, idx, words))
    below = (s.get("share_below") or {}).get("0.1")
    run_text = (f"{below * 100:.1f} % of {s.get('count', 0):,} distances below 10 cm" if isinstance(below, float)
                else None)
    if claim:
        parts.append(H.reference(CLAIMS[claim], run_text, ctx.this_run))
    else:
        parts.append(H.note(NO_PAPER_VALUE.get(kind, "No value of the paper is comparable with this comparison.")))
    xyz = None
    exported = _distance_cloud(path.parent)
    cloud = None
    if exported is not None:  # the evaluation's export: compared points with a distance field
        xyz, d, cloud = exported[0], exported[1], exported[2]
    else:
        cloud = _compared_cloud(ctx, path, s) or (inputs.get("compared") if inputs.get("compared") and
                                                  Path(inputs["compared"]).is_file() else None)
        if cloud is not None and d is not None:
            xyz = _read_xyz(cloud)
    if xyz is not None and d is not None and len(xyz) == len(d):
        sec.artefacts.append(cloud)
        keep = ceiling_mask(xyz[:, 2])
        cut = int((~keep).sum())
        hi = float(np.nanpercentile(np.abs(d), 98))
        parts.append(_render(ctx, sec, [Layer(xyz[keep], np.abs(d[keep]))], f"c2c_render_{idx}", "top",
                             f"Compared cloud coloured by distance to {words} (Figs. 11/16-like; colour scale "
                             f"0–{hi * 100:.0f} cm, the 98th percentile)"
                             + (f"; {cut:,} ceiling points removed" if cut else ""),
                             scalar_label="distance (m)", cmap="jet", clim=(0.0, hi)))
        html3d, n3 = view_html(f"view3d_c2c_{idx}", [CloudTrace(xyz, "compared cloud", np.abs(d), scalar_label="m",
                                                                clim=(0.0, hi))],
                               f"Compared cloud coloured by distance to {words} (interactive)")
        sec.views3d.append(html3d)
        sec.notes.append(f"view3d_c2c_{idx}: {n3} points")
    parts.append(stage_figures(ctx, path.parent, sec, skip={"c2c_histogram.png"}))
    return "".join(parts), kind


def cross_section(xyz: np.ndarray, axis: int, centre: float, half_width: float) -> np.ndarray:
    """Mask of the points within `half_width` of the plane ``coordinate[axis] = centre``."""
    return np.abs(xyz[:, axis] - centre) <= half_width


def _fig17(ctx: Context, sec: Section, livox: np.ndarray, vlp: np.ndarray, half_width: float = 0.15) -> str:
    """Fig. 17-like vertical cross section through both maps (VLP-16 below, Livox on top)."""
    span = np.ptp(livox[:, :2], axis=0)
    axis = 1 if span[0] >= span[1] else 0  # cut across the shorter extent, along the longer one
    centre = float(np.median(livox[:, axis]))
    ml, mv = cross_section(livox, axis, centre, half_width), cross_section(vlp, axis, centre, half_width)
    if not ml.any() and not mv.any():
        return ""
    along = 1 - axis
    fig, ax = F.new_figure(7.4, 3.4)
    ax.scatter(vlp[mv, along], vlp[mv, 2], s=1.2, color="#d62728", lw=0, label=f"VLP-16 ({int(mv.sum()):,} points)",
               rasterized=True)
    ax.scatter(livox[ml, along], livox[ml, 2], s=1.2, color="#1f5fbf", lw=0,
               label=f"Livox + mirror ({int(ml.sum()):,} points)", rasterized=True)
    z = np.concatenate([livox[ml, 2], vlp[mv, 2]])
    pad = 0.05 * max(float(np.ptp(z)), 0.5)
    ax.set_ylim(float(z.min()) - pad, float(z.max()) + pad)
    ax.set_xlabel(f"{'xy'[along]} (m)")
    ax.set_ylabel("z (m)")
    ax.legend(fontsize=7, markerscale=6, loc="upper right")
    ax.set_title(f"Cross section {'xy'[axis]} = {centre:.2f} m ± {half_width * 100:.0f} cm (Fig. 17-like)", fontsize=9)
    f = F.save_png(fig, ctx.fig("maps_cross_section"))
    sec.figures.append(f)
    return ctx.figure(f, f"Cross section through both maps at {'xy'[axis]} = {centre:.2f} m, "
                         f"{half_width * 200:.0f} cm thick: {int(ml.sum()):,} Livox + mirror points (blue, drawn on top) "
                         f"and {int(mv.sum()):,} VLP-16 points (red)")


def _band_note(livox: np.ndarray | None, vlp: np.ndarray | None) -> str:
    from reports.sections.coverage import rig_band, vlp16_band

    text = (f"The two maps reach different heights because the sensors see different bands: the rig a "
            f"{rig_band()} (DESIGN.md §3; not centred on that plane, so its mounting decides where it looks), the "
            f"VLP-16 {vlp16_band()}. ")
    ext = []
    for name, xyz in (("Livox + mirror", livox), ("VLP-16", vlp)):
        if xyz is not None and len(xyz):
            z = np.percentile(xyz[:, 2], [0.5, 99.5])
            ext.append(f"{name} z {z[0]:.2f}…{z[1]:.2f} m (0.5–99.5 %)")
    return H.note(text + "This run: " + "; ".join(ext) + ".") if ext else ""


def build(ctx: Context) -> Section | None:
    maps = ctx.find(name="map.ply")
    c2cs = ctx.find(name="c2c.json")
    if not maps and not c2cs:
        return None
    sec = Section("maps", "", "")
    parts = []
    livox = [p for p in maps if not _is_vlp(p)]
    vlp = [p for p in maps if _is_vlp(p)]
    clouds: dict[Path, np.ndarray] = {}
    if livox or vlp:
        parts.append("<h3>Maps</h3>")
        for p in livox[:1] + vlp[:1]:
            clouds[p] = _read_xyz(p)
            sec.artefacts.append(p)
        layers = []
        if vlp:
            layers.append(Layer(clouds[vlp[0]], color="#d62728", label="VLP-16"))
        if livox:
            layers.append(Layer(clouds[livox[0]], color="#1f5fbf", label="Livox + mirror"))
        if len(layers) == 2:  # VLP-16 first, the Livox drawn over it (as in the paper)
            parts.append(_render(ctx, sec, layers, "maps_overlay_iso", "iso",
                                 "Livox + mirror (blue, drawn on top) and VLP-16 (red) maps (Fig. 9-like)", stack=True))
            top = [Layer(ly.xyz[ceiling_mask(ly.xyz[:, 2])], color=ly.color, label=ly.label) for ly in layers]
            cut = sum(len(a.xyz) - len(b.xyz) for a, b in zip(layers, top, strict=True))
            parts.append(_render(ctx, sec, top, "maps_overlay_top", "top",
                                 "Top-down view, Livox + mirror (blue) on top of the VLP-16 (red) (Fig. 10-like)"
                                 + (f"; {cut:,} ceiling points removed" if cut else ""), stack=True))
            parts.append(_fig17(ctx, sec, clouds[livox[0]], clouds[vlp[0]]))
        for p, label, fig in ((livox[0] if livox else None, "Livox + mirror", "Fig. 14"),
                              (vlp[0] if vlp else None, "VLP-16", "Fig. 15")):
            if p is None:
                continue
            xyz = clouds[p]
            parts.append(_render(ctx, sec, [Layer(xyz, xyz[:, 2])], f"map_side_{'vlp' if _is_vlp(p) else 'livox'}",
                                 "side", f"Side view of the {label} map coloured by height ({fig}-like; "
                                 f"{ctx.rel(p)}, {len(xyz):,} points, z {xyz[:, 2].min():.2f}…{xyz[:, 2].max():.2f} m)",
                                 scalar_label="z (m)"))
        parts.append(_band_note(clouds[livox[0]] if livox else None, clouds[vlp[0]] if vlp else None))
        traces = []
        if vlp:
            traces.append(CloudTrace(clouds[vlp[0]], "VLP-16 map", color="#d62728"))
        if livox:
            traces.append(CloudTrace(clouds[livox[0]], "Livox + mirror map", color="#1f5fbf"))
        html3d, n3 = view_html("view3d_maps", traces, "Maps (interactive: drag to rotate, scroll to zoom)")
        sec.views3d.append(html3d)
        sec.notes.append(f"view3d_maps: {n3} points")
    kinds = []
    for i, c in enumerate(c2cs):
        html, kind = _c2c(ctx, c, sec, i)
        parts.append(html)
        kinds.append(kind)
    sec.title = title_for(kinds, bool(maps))
    sec.html = "".join(parts)
    return sec


def title_for(kinds: list[str], has_maps: bool) -> str:
    """The section title, from what was compared."""
    if not kinds:
        return "Maps (Figs. 9-17)"
    words = list(dict.fromkeys(REFERENCE_KINDS.get(k, UNRECORDED_KIND)[0] for k in kinds))  # the headings' words
    figs = "Figs. 9-18" if "VLP-16 map" in kinds else "Figs. 11, 12, 16"
    return ("Maps and c" if has_maps else "C") + "loud-to-cloud distances to " + " and ".join(words) + f" ({figs})"
