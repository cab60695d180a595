"""Trajectory-error section: APE/RPE (evo) of each evaluated trajectory against the reference.

Artefacts: the evaluation's ``trajectory.json`` (statistics, alignment) with
``trajectory_errors.csv`` (metric, rmse, mean, median, std, min, max) and its figures, one
folder per evaluated trajectory (the folder name says which: e.g. ``trajectory_mapping``,
``trajectory_ekf``); other ``ape*.json`` / ``rpe*.json`` summaries are listed as they are.
"""

from __future__ import annotations

from pathlib import Path

from reports import html as H
from reports.sections import Context, Section, read_json, stage_figures
from reports.sections.generic import json_summary


def _label(folder) -> str:
    name = folder.name
    return name[len("trajectory_"):] if name.startswith("trajectory_") else name


def build(ctx: Context) -> Section | None:
    import pandas as pd

    evals = ctx.find(name="trajectory.json")
    others = [p for p in ctx.find(suffix=".json") if p.name.startswith(("ape", "rpe"))]
    if not evals and not others:
        return None
    sec = Section("trajectory", "", "")
    parts = []
    rows = []
    for p in evals:
        d = read_json(p)
        sec.artefacts.append(p)
        ape, rpe = d.get("ape") or {}, d.get("rpe") or {}
        rows.append([_label(p.parent), d.get("n_matched"), d.get("alignment", "–"),
                     ape.get("rmse"), ape.get("max"), rpe.get("rmse"), ape.get("unit", "m")])
    if len(rows) > 1:
        parts.append(H.table(["trajectory", "poses matched", "alignment", "APE RMSE", "APE max", "RPE RMSE", "unit"],
                             rows, caption="All evaluated trajectories against the reference (evo)"))
        base = [r for r in rows if r[0] in ("ekf", "odometry", "ekf_odometry")]
        best = min(rows, key=lambda r: r[3] if isinstance(r[3], float) else float("inf"))
        if base and isinstance(base[0][3], float) and isinstance(best[3], float) and best[3] > 0:
            parts.append(H.note(f"APE RMSE of {best[0]} is {base[0][3] / best[3]:.1f}× lower than that of "
                                f"{base[0][0]} ({ctx.this_run})."))
    for p in evals:
        parts.append(f"<h3>{H.esc(_label(p.parent))} — {H.esc(ctx.rel(p))}</h3>")
        tab = p.parent / "trajectory_errors.csv"
        d = read_json(p)
        rec = ctx.stage_inputs(p.parent)
        ref, est = rec.get("reference") or d.get("reference"), rec.get("estimate") or d.get("estimate")
        for q in (ref, est):
            if isinstance(q, str | Path) and Path(q).is_absolute():
                sec.inputs.append(Path(q))
        parts.append(H.note(f"reference: {ref or 'not recorded'}; estimate: {est or 'not recorded'}"))
        if d.get("alignment_requested") and d.get("alignment_requested") != d.get("alignment"):
            parts.append(H.warning(f"{d['alignment_requested']} alignment was asked for; {d.get('alignment')} was "
                                   "applied (see the warnings)."))
        for w in d.get("warnings") or []:
            parts.append(H.warning(str(w)))
        if tab.is_file():
            df = pd.read_csv(tab)
            sec.artefacts.append(tab)
            parts.append(H.table(list(df.columns), df.itertuples(index=False, name=None),
                                 caption=f"APE / RPE after {d.get('alignment', '?')} alignment, "
                                         f"{d.get('n_matched', '?')} matched poses"))
        else:
            parts.append(json_summary(ctx, sec, p))
        parts.append(stage_figures(ctx, p.parent, sec))
    for p in others:
        parts.append(json_summary(ctx, sec, p, caption=f"Trajectory errors ({ctx.this_run})"))
    sec.html = "".join(parts)
    return sec
