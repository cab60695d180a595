"""Table 1 section: the run's planar-feature statistics beside the paper's printed values.

Artefact: ``table.csv`` with the columns of DESIGN.md §4 (``feature, mu_ref_m, sigma_ref_m,
mu_sys_m, sigma_sys_m, n_ref, n_sys, distance_m`` and a ``cumulative`` row) and the Fig. 4-like
figures the evaluation saved beside it.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from reports import figures as F
from reports import html as H
from reports.paper import PAPER, TABLE1
from reports.sections import Context, Section, stage_figures
from toolkit.evaluation.planes import short_name

COLUMNS = ("feature", "mu_ref_m", "sigma_ref_m", "mu_sys_m", "sigma_sys_m", "n_ref", "n_sys", "distance_m")


def find_tables(ctx: Context) -> list[Path]:
    import pandas as pd

    out = []
    for p in ctx.find(name="table.csv"):
        try:
            cols = set(pd.read_csv(p, nrows=0).columns)
        except (ValueError, OSError):
            continue
        if set(COLUMNS) <= cols:
            out.append(p)
    return out


def _planes_json(path: Path) -> dict:
    """planes.json beside table.csv (flags, the cumulative note), {} when absent."""
    from reports.sections import read_json

    p = path.parent / "planes.json"
    if not p.is_file():
        return {}
    d = read_json(p)
    return d if isinstance(d, dict) else {}


def _one(ctx: Context, path: Path, sec: Section) -> str:
    import pandas as pd

    df = pd.read_csv(path)
    df["feature"] = df["feature"].astype(str)
    info = _planes_json(path)
    if info:
        sec.artefacts.append(path.parent / "planes.json")
    few = {r.get("feature") for r in info.get("rows") or [] if isinstance(r, dict) and r.get("few_points")}
    threshold = info.get("min_system_points")
    rows = []
    for _, r in df.iterrows():
        ref = TABLE1.get(r["feature"])
        d = r["distance_m"]
        name = r["feature"] + (" *" if r["feature"] in few else "")
        rows.append([name, H.mm(r["mu_ref_m"]), H.mm(r["sigma_ref_m"]), H.cm(r["mu_sys_m"]),
                     H.cm(r["sigma_sys_m"]), "–" if not np.isfinite(d) else f"{d:.0f} m",
                     int(r["n_ref"]), int(r["n_sys"]),
                     *(["–"] * 5 if ref is None else
                       [H.mm(ref[0]), H.mm(ref[1]), H.cm(ref[2]), H.cm(ref[3]),
                        "–" if ref[4] is None else f"{ref[4]:.0f} m"])])
    out = [f"<h3>{H.esc(ctx.rel(path))}</h3>",
           H.table(["feature", "μ_tls", "σ_tls", "μ_livox", "σ_livox", "distance", "n_tls", "n_livox",
                    "paper μ_tls", "paper σ_tls", "paper μ_livox", "paper σ_livox", "paper distance"], rows,
                   caption=f"Distances to planes fitted by PCA to the reference points: {ctx.this_run} (left) "
                           f"and the values printed in {PAPER}, Table 1, measured on real data (right, "
                           "labelled paper)")]
    note = info.get("note")
    if not isinstance(note, str):  # an older planes stage: say what the cumulative row is all the same
        note = ("cumulative: each feature resampled to a common in-plane density (the sparsest feature's) before "
                "pooling, so its n are the resampled counts, not the sum of the rows.")
    out.append(H.note("Note: " + note))
    if few:
        out.append(H.warning(f"* fewer than {threshold} system points (min_system_points of the features "
                             f"config): {', '.join(sorted(few))} — σ_livox of so few points is not a reliable "
                             "precision figure."))
    feats = [f for f in df["feature"] if f != "cumulative"]
    if feats:
        sub = df.set_index("feature").loc[feats]
        x = np.arange(len(feats))
        fig, (a1, a2) = F.new_figure(7.2, 3.0, ncols=2)
        for ax, col, k, lab in ((a1, "mu_sys_m", 2, "μ_livox"), (a2, "sigma_sys_m", 3, "σ_livox")):
            ax.bar(x - 0.2, np.abs(sub[col].to_numpy()) * 100, 0.4, color=F.BLUE,
                   label=f"{ctx.this_run} (|μ|)" if k == 2 else ctx.this_run)
            paper = [TABLE1[f][k] * 100 if f in TABLE1 else math.nan for f in feats]
            ax.bar(x + 0.2, paper, 0.4, color=F.GREY, label="paper (real data)")
            ax.set_xticks(x, [short_name(f, 12) for f in feats], rotation=30 if len(feats) > 8 else 0)
            ax.set_ylabel(f"{lab} (cm)")
            ax.legend(fontsize=7)
        f = F.save_png(fig, ctx.fig(f"table1_{path.parent.name}"))
        out.append(ctx.figure(f, f"Table 1 per feature ({len(feats)} features): {ctx.this_run} against the "
                                 "paper's printed values (real data)"))
        sec.figures.append(f)
    out.append(stage_figures(ctx, path.parent, sec))
    return "".join(out)


def build(ctx: Context) -> Section | None:
    tables = find_tables(ctx)
    if not tables:
        return None
    sec = Section("planes", "", "")
    parts = []
    for t in tables:
        sec.artefacts.append(t)
        parts.append(_one(ctx, t, sec))
    sec.html = "".join(parts)
    return sec
