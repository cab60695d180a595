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

#: axis labels (with units) of the sync stage's timing columns (toolkit.sync.run.timing_series)
LABELS = {
    "t_host": "host arrival time since the first packet (s)",
    "time_s": "time (s)",
    "t": "time (s)",
    "sample": "sample",
    "controller_time_s": "controller\nclock (s)",
    "pps": "PPS line\n(0 low / 1 high)",
    "livox_fraction_s": "Livox time since\nlast PPS edge (s)",
    "helper_register_s": "helper register:\nwhole second (s)",
    "robust_second_s": "robust estimate:\nwhole second (s)",
}


def label(column: str) -> str:
    """Axis label with unit of a timing column; an unknown column keeps its name, with the unit
    its suffix says (``_s`` seconds, ``_m`` metres)."""
    if column in LABELS:
        return LABELS[column]
    unit = {"_s": " (s)", "_m": " (m)", "_ms": " (ms)", "_us": " (µs)", "_rad": " (rad)"}
    for suf, u in unit.items():
        if column.endswith(suf):
            return column[: -len(suf)].replace("_", " ") + u
    return column.replace("_", " ")


def pps_edges(pps: np.ndarray) -> int:
    """Rising edges of a PPS level series (0 → non-zero)."""
    v = np.nan_to_num(np.asarray(pps, dtype=float), nan=0.0) > 0.5
    return int(np.count_nonzero(v[1:] & ~v[:-1]))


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
        ax.set_ylabel(label(c), fontsize=7, rotation=0, ha="right", va="center")
        ax.tick_params(labelsize=7)
    axes[-1].set_xlabel(label(xcol) if xcol else "sample")
    fig.suptitle("Synchronisation signals, register and timers (Fig. 7-like)", fontsize=10)
    f = F.save_png(fig, ctx.fig(f"sync_timing_{k}"))
    sec.figures.append(f)
    span = float(np.nanmax(x) - np.nanmin(x)) if len(x) else 0.0
    text = f"Timing diagram from {ctx.rel(path)}: {len(df):,} samples over {span:.2f} s"
    if "pps" in df.columns:
        n = pps_edges(df["pps"].to_numpy())
        text += f", {n} PPS rising edge{'s' if n != 1 else ''}"
        if n == 0:
            text += " (the capture is shorter than the PPS period or the PPS line is not seen: nothing to sync on)"
    return ctx.figure(f, text)


def _health(ctx: Context, sec: Section, path: Path) -> str:
    """The sync stage's own summary rows when it provides them, else every field."""
    d = read_json(path)
    try:
        from toolkit.sync.health import health_rows

        rows = health_rows(d)
    except (ImportError, KeyError, TypeError):
        return json_summary(ctx, sec, path, caption=f"Capture health ({ctx.this_run})")
    sec.artefacts.append(path)
    out = [f"<h3>{H.esc(ctx.rel(path))}</h3>",
           H.kv_table([(k.strip(), v) for k, v in rows], caption=f"Capture health ({ctx.this_run})")]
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
