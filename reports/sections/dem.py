"""DEM section (paper Figs. 19–22): vertical differences to the DEM, cross sections, gap filling.

Artefacts: ``dem.json`` (count, excluded, mean, std, median, rms in metres),
``differences.parquet`` (column ``dz``), and the figures the evaluation saved beside them
(difference map, cross sections, gap-filled DEM).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from reports import figures as F
from reports import html as H
from reports.paper import CLAIMS
from reports.sections import Context, Section, read_json, stage_figures

#: without classes, a point more than this above the DEM is drawn as non-ground (a roof, a
#: canopy, a wall: what a bare-earth DEM does not model)
NON_GROUND_DZ_M = 0.5
GROUND_CLASS = 2  # ASPRS
#: the stage figures this section redraws (with units, non-ground marked, at a readable scale)
REDRAWN = ("cross_section_", "dem_gap_fill")


def _inputs(ctx: Context, folder: Path) -> tuple[Path | None, Path | None]:
    """(cloud, DEM) behind a DEM evaluation: its stage record, else the run's inputs."""
    rec = ctx.stage_inputs(folder)
    cands = list(rec.values()) + list(ctx.run_inputs)
    cloud = next((p for p in cands if p.suffix.lower() in (".laz", ".las", ".ply", ".pcd") and p.is_file()), None)
    dem = next((p for p in cands if p.suffix.lower() in (".tif", ".tiff", ".asc") and p.is_file()
                and "filled" not in p.name), None)
    return cloud, dem


def _classes(cloud: Path | None) -> np.ndarray | None:
    """ASPRS classes of the cloud's points when it has some (not all 0/1 = never classified)."""
    if cloud is None:
        return None
    from toolkit.io.clouds import read_cloud

    c = read_cloud(cloud)
    cls = c.fields.get("classification")
    if cls is None:
        return None
    cls = np.asarray(cls)
    return cls if np.isin(cls, (0, 1), invert=True).any() else None


def _cross_section(ctx: Context, sec: Section, csv: Path, cls: np.ndarray | None, k: int) -> str:
    """Fig. 20/21-like profile: the DEM under each point, ground points and non-ground ones marked."""
    import pandas as pd

    df = pd.read_csv(csv)
    sec.artefacts.append(csv)
    if not {"chainage_m", "z", "dz"} <= set(df.columns) or df.empty:
        return ""
    ch, z, dz = (df[c].to_numpy(dtype=float) for c in ("chainage_m", "z", "dz"))
    dem_z = z - dz
    if cls is not None and "index" in df.columns and df["index"].max() < len(cls):
        pc = cls[df["index"].to_numpy(dtype=np.int64)]
        non = pc != GROUND_CLASS
        how = "by the cloud's classes (ASPRS 2 = ground; others: buildings, vegetation, unclassified)"
    else:
        non = np.nan_to_num(dz, nan=0.0) > NON_GROUND_DZ_M
        how = (f"the cloud has no classes, so points more than {NON_GROUND_DZ_M:g} m above the DEM are taken for "
               "non-ground (roofs, canopy, walls)")
    order = np.argsort(ch)
    fig, ax = F.new_figure(7.4, 3.4)
    ok = np.isfinite(dem_z[order])
    ax.plot(ch[order][ok], dem_z[order][ok], color="k", lw=0.8, label="DEM under the points")
    ax.scatter(ch[~non], z[~non], s=1.5, color=F.BLUE, lw=0, label=f"ground ({int((~non).sum()):,})",
               rasterized=True)
    ax.scatter(ch[non], z[non], s=2.5, color="#e67e22", marker="x", lw=0.5,
               label=f"non-ground ({int(non.sum()):,})", rasterized=True)
    ax.set_xlabel("chainage along the section (m)")
    ax.set_ylabel("height (m)")
    ax.legend(fontsize=7, markerscale=4, loc="best")
    name = csv.stem.replace("cross_section_", "")
    ax.set_title(f"Cross section {name} (Fig. 20/21-like)", fontsize=9)
    f = F.save_png(fig, ctx.fig(f"dem_cross_section_{k}_{name}"))
    sec.figures.append(f)
    return ctx.figure(f, f"Cross section {name}: {len(df):,} points of the corridor, {int(non.sum()):,} of them "
                         f"non-ground (orange ×, {how}); dz statistics count every point with a DEM height")


def _gap_fill(ctx: Context, sec: Section, folder: Path, dem_path: Path | None, margin: int = 8) -> str:
    """Fig. 22-like: the DEM's nodata cells filled with the system's points, cropped to the
    window that holds the filled cells so they are visible."""
    filled_path = folder / "dem_filled.tif"
    if not filled_path.is_file():  # the stage's --fill-gaps file, wherever its config put it
        fg = (ctx.stage_record(folder).get("config") or {}).get("fill_gaps")
        if isinstance(fg, str):
            filled_path = Path(fg) if Path(fg).is_absolute() else folder / fg
    if dem_path is None or not filled_path.is_file():
        return ""
    from toolkit.io.dem import read_dem

    orig, filled = read_dem(dem_path), read_dem(filled_path)
    if orig.z.shape != filled.z.shape:
        return ""
    sec.artefacts.append(filled_path)
    sec.inputs.append(dem_path)
    new = np.isnan(orig.z) & np.isfinite(filled.z)
    gaps = np.isnan(orig.z)
    if not new.any():
        return H.note(f"Gap filling: none of the {int(gaps.sum()):,} nodata cells got points.")
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Rectangle

    t = orig.transform
    cell = abs(t.a)
    # the zoom: the block of `block` × `block` cells holding the most filled cells, with a margin
    block = max(int(round(40.0 / cell)), 8)
    rows, cols = np.nonzero(new)
    keys, counts = np.unique(np.column_stack([rows // block, cols // block]), axis=0, return_counts=True)
    br, bc = keys[np.argmax(counts)]
    r0, r1 = max(br * block - margin, 0), min((br + 1) * block + margin, new.shape[0])
    c0, c1 = max(bc * block - margin, 0), min((bc + 1) * block + margin, new.shape[1])
    red, grey = ListedColormap(["#e00000"]), ListedColormap(["#8c8c8c"])

    def draw(ax, sl_r, sl_c, title):
        x0, y0 = t.c + sl_c.start * t.a, t.f + sl_r.start * t.e
        ext = (x0, x0 + (sl_c.stop - sl_c.start) * t.a, y0 + (sl_r.stop - sl_r.start) * t.e, y0)
        im = ax.imshow(orig.z[sl_r, sl_c], extent=ext, cmap="terrain", interpolation="nearest")
        ax.imshow(np.where(gaps & ~new, 1.0, np.nan)[sl_r, sl_c], extent=ext, cmap=grey, interpolation="nearest")
        ax.imshow(np.where(new, 1.0, np.nan)[sl_r, sl_c], extent=ext, cmap=red, interpolation="nearest")
        ax.set_xlabel("easting (m)")
        ax.set_ylabel("northing (m)")
        ax.ticklabel_format(useOffset=False, style="plain")
        ax.tick_params(labelsize=6)
        ax.set_title(title, fontsize=8)
        return im, ext

    fig, (a1, a2) = F.new_figure(9.0, 4.6, ncols=2)
    im, _ = draw(a1, slice(0, new.shape[0]), slice(0, new.shape[1]), "whole DEM")
    _, ext = draw(a2, slice(r0, r1), slice(c0, c1),
                  f"zoom: {int(new[r0:r1, c0:c1].sum()):,} filled cells in {(c1 - c0) * cell:.0f} m × "
                  f"{(r1 - r0) * cell:.0f} m")
    a1.add_patch(Rectangle((min(ext[0], ext[1]), min(ext[2], ext[3])), abs(ext[1] - ext[0]), abs(ext[3] - ext[2]),
                           fill=False, ec="k", lw=1.0))
    fig.colorbar(im, ax=[a1, a2], label="DEM height (m)", shrink=0.8)
    a2.plot([], [], "s", color="#e00000", label=f"filled from the system's points ({int(new.sum()):,} cells)")
    a2.plot([], [], "s", color="#8c8c8c", label=f"still nodata ({int((gaps & ~new).sum()):,} cells)")
    a2.legend(fontsize=6, loc="lower left")
    fig.suptitle("DEM gap filling (Fig. 22-like)", fontsize=9)
    f = F.save_png(fig, ctx.fig(f"dem_gap_fill_{folder.name}"))
    sec.figures.append(f)
    return ctx.figure(f, f"Gap filling (Fig. 22-like): {int(new.sum()):,} of the DEM's {int(gaps.sum()):,} nodata cells "
                         f"filled (red; grey: still nodata), {cell:g} m cells; right: the {(c1 - c0) * cell:.0f} m × "
                         f"{(r1 - r0) * cell:.0f} m window with the most filled cells "
                         f"({int(new[r0:r1, c0:c1].sum()):,}), framed on the left")


def build(ctx: Context) -> Section | None:
    import pandas as pd

    found = ctx.find(name="dem.json")
    if not found:
        return None
    sec = Section("dem", "", "")
    parts = []
    for i, p in enumerate(found):
        run_claim = None
        s = read_json(p)
        sec.artefacts.append(p)
        rows = [("points compared", s.get("count")), ("points excluded (outside DEM / nodata)", s.get("excluded"))]
        rows += [(k, H.cm(s.get(k), 2)) for k in ("mean", "std", "median", "rms", "min", "max") if k in s]
        for k, v in (s.get("percentiles") or {}).items():
            rows.append((f"percentile {k}", H.cm(v, 2)))
        parts.append(f"<h3>{H.esc(ctx.rel(p))}</h3>")
        parts.append(H.kv_table(rows, caption=f"dz = z_cloud − DEM(x, y), bilinear between cell centres "
                                              f"({ctx.this_run})"))
        diff = p.parent / "differences.parquet"
        if diff.is_file():
            sec.artefacts.append(diff)
            dz = pd.read_parquet(diff, columns=["dz"])["dz"].to_numpy(dtype=float)
            fin = dz[np.isfinite(dz)]
            if fin.size:
                big = float(np.mean(np.abs(fin) > 0.30))
                run_claim = f"{big * 100:.1f} % of {fin.size:,} points differ from the DEM by more than 30 cm"
                lim = float(np.percentile(np.abs(fin), 99.5)) * 100
                f = F.histogram(fin, ctx.fig(f"dem_hist_{i}"), "dz (cm)", "Cloud − DEM vertical differences",
                                scale=100.0, value_range=(-max(lim, 35.0), max(lim, 35.0)), marks=(-30.0, 30.0),
                                unit="cm")
                sec.figures.append(f)
                parts.append(ctx.figure(f, f"Histogram of {fin.size:,} vertical differences (from differences.parquet), "
                                           "±30 cm marked"))
        gap = p.parent / "gap_fill.json"
        if gap.is_file():
            g = read_json(gap)
            sec.artefacts.append(gap)
            parts.append(H.kv_table([(k.replace("_", " "), v) for k, v in g.items()],
                                    caption="DEM gap filling with the system's points (Fig. 22)"))
        for c in s.get("cross_sections") or []:
            dzs = c.get("dz") or {}
            parts.append(H.note(f"Cross section {c.get('name')}: {c.get('n_points', 0):,} points within "
                                f"±{(c.get('width_m') or 0) / 2:g} m over {c.get('length_m', 0):.0f} m; "
                                + ", ".join(f"{k} dz {H.cm(v, 1)}" for k, v in dzs.items()
                                            if isinstance(v, int | float) and k != "count")))
        cloud, dem_path = _inputs(ctx, p.parent)
        if cloud is not None:
            sec.inputs.append(cloud)
        cls = _classes(cloud)
        for k, csv in enumerate(sorted(p.parent.glob("cross_section_*.csv"))):
            parts.append(_cross_section(ctx, sec, csv, cls, k))
        parts.append(_gap_fill(ctx, sec, p.parent, dem_path))
        parts.append(H.reference(CLAIMS["dem"], run_claim, ctx.this_run))
        if ctx.simulated:
            parts.append(H.note("In a simulation the DEM is the exact bare earth of the scene the cloud was cast "
                                "on, so dz here measures the toolkit, not the terrain model; the paper's 30 cm "
                                "discrepancies come from a real DEM of another date and resolution."))
        skip = {q.name for q in p.parent.glob("*.png") if q.name.startswith(REDRAWN)}
        parts.append(stage_figures(ctx, p.parent, sec, skip=skip))
    sec.html = "".join(parts)
    return sec
