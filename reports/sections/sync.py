"""Capture health and the Fig. 7-like timing diagram (paper §4).

Artefacts: the sync stage's health JSON (a ``*health*.json``) and the series behind the timing
diagram (a ``*timing*.csv|parquet`` beside it: one row per sample, numeric columns such as the
controller time, PPS level, Livox fractional time, helper register), plus any figures there.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from reports import figures as F
from reports import html as H
from reports.sections import Context, Section, read_json, stage_figures
from reports.sections.generic import json_summary


def _timing_figure(ctx: Context, sec: Section, path: Path, k: int) -> str:
    import pandas as pd

    df = pd.read_parquet(path) if path.suffix == ".parquet" else pd.read_csv(path)
    sec.artefacts.append(path)
    cols = [c for c in df.columns if np.issubdtype(df[c].dtype, np.number) or df[c].dtype == bool]
    if not cols:
        return ""
    xcol = next((c for c in ("sample", "index", "t_host", "time_s", "t") if c in cols), None)
    ys = [c for c in cols if c != xcol][:6]
    x = df[xcol].to_numpy() if xcol else np.arange(len(df))
    fig, axes = F.new_figure(7.0, 1.3 * len(ys) + 0.6, nrows=len(ys), sharex=True)
    axes = np.atleast_1d(axes)
    for ax, c in zip(axes, ys, strict=True):
        ax.step(x, df[c].to_numpy(dtype=float), where="post", lw=0.9, color=F.BLUE)
        ax.set_ylabel(c, fontsize=7, rotation=0, ha="right")
        ax.tick_params(labelsize=7)
    axes[-1].set_xlabel(xcol or "sample")
    fig.suptitle("Synchronisation signals, register and timers (Fig. 7-like)", fontsize=10)
    f = F.save_png(fig, ctx.fig(f"sync_timing_{k}"))
    sec.figures.append(f)
    return ctx.figure(f, f"Timing diagram from {ctx.rel(path)}")


def _health(ctx: Context, sec: Section, path: Path) -> str:
    """The sync stage's own summary rows when it provides them, else every field."""
    d = read_json(path)
    try:
        from toolkit.sync.health import health_rows

        rows = health_rows(d)
    except (ImportError, KeyError, TypeError):
        return json_summary(ctx, sec, path, caption="Capture health (this run)")
    sec.artefacts.append(path)
    out = [f"<h3>{H.esc(ctx.rel(path))}</h3>",
           H.kv_table([(k.strip(), v) for k, v in rows], caption="Capture health (this run)")]
    m = d.get("methods") or {}
    ranges = m.get("disagreement_ranges_s") or []
    if ranges:
        out.append(H.note(f"The paper's helper register and the robust estimator disagree on the whole second "
                          f"in {len(ranges)} interval(s): "
                          + ", ".join(f"{a:.3f}–{b:.3f} s" for a, b in ranges[:10])
                          + (" …" if len(ranges) > 10 else "")))
    else:
        out.append(H.note(f"Helper register (paper) and robust estimator agree on every packet "
                          f"(method used: {m.get('selected', '?')})."))
    return "".join(out)


def build(ctx: Context) -> Section | None:
    health = [p for p in ctx.find(suffix=".json") if "health" in p.name]
    timing = [p for p in ctx.files() if "timing" in p.name and p.suffix in (".csv", ".parquet")]
    if not health and not timing:
        return None
    sec = Section("sync", "", "")
    parts = []
    for p in health:
        parts.append(_health(ctx, sec, p))
    for k, p in enumerate(timing):
        parts.append(_timing_figure(ctx, sec, p, k))
    for folder in sorted({p.parent for p in health + timing}):
        parts.append(stage_figures(ctx, folder, sec))
    sec.html = "".join(parts)
    return sec
