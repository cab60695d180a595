"""DEM section (paper Figs. 19–22): vertical differences to the DEM, cross sections, gap filling.

Artefacts: ``dem.json`` (count, excluded, mean, std, median, rms in metres),
``differences.parquet`` (column ``dz``), and the figures the evaluation saved beside them
(difference map, cross sections, gap-filled DEM).
"""

from __future__ import annotations

import numpy as np

from reports import figures as F
from reports import html as H
from reports.paper import CLAIMS
from reports.sections import Context, Section, read_json, stage_figures


def build(ctx: Context) -> Section | None:
    import pandas as pd

    found = ctx.find(name="dem.json")
    if not found:
        return None
    sec = Section("dem", "", "")
    parts = []
    for i, p in enumerate(found):
        s = read_json(p)
        sec.artefacts.append(p)
        rows = [("points compared", s.get("count")), ("points excluded (outside DEM / nodata)", s.get("excluded"))]
        rows += [(k, H.cm(s.get(k), 2)) for k in ("mean", "std", "median", "rms", "min", "max") if k in s]
        for k, v in (s.get("percentiles") or {}).items():
            rows.append((f"percentile {k}", H.cm(v, 2)))
        parts.append(f"<h3>{H.esc(ctx.rel(p))}</h3>")
        parts.append(H.kv_table(rows, caption="dz = z_cloud − DEM(x, y), bilinear between cell centres"))
        diff = p.parent / "differences.parquet"
        if diff.is_file():
            sec.artefacts.append(diff)
            dz = pd.read_parquet(diff, columns=["dz"])["dz"].to_numpy(dtype=float)
            fin = dz[np.isfinite(dz)]
            if fin.size:
                big = float(np.mean(np.abs(fin) > 0.30))
                parts.append(H.note(f"This run: {big * 100:.1f} % of {fin.size:,} points differ from the DEM by "
                                    "more than 30 cm."))
                lim = float(np.percentile(np.abs(fin), 99.5)) * 100
                f = F.histogram(fin, ctx.fig(f"dem_hist_{i}"), "dz (cm)", "Cloud − DEM vertical differences",
                                scale=100.0, value_range=(-max(lim, 35.0), max(lim, 35.0)), marks=(-30.0, 30.0),
                                unit="cm")
                sec.figures.append(f)
                parts.append(ctx.figure(f, "Histogram of vertical differences (from differences.parquet)"))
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
        parts.append(H.reference(CLAIMS["dem"]))
        parts.append(stage_figures(ctx, p.parent, sec))
    sec.html = "".join(parts)
    return sec
