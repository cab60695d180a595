"""Calibration section: parameters with σ, correlation, stations, history, residuals, models.

Artefacts: calibration JSON files (DESIGN.md §4; recognised by ``mirror_plane`` + ``axis`` +
``rms_m``), optional residual tables (``*residual*.parquet|csv`` beside them) and the
simulator's ``truth.json`` when the run is simulated.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from reports import figures as F
from reports import html as H
from reports.sections import Context, Section, read_json, stage_figures

NAMES = ("a", "b", "c", "d", "py", "pz", "fi", "ka")
ANGLES = {"fi", "ka"}


def find_calibrations(ctx: Context) -> list[tuple[Path, dict]]:
    out = []
    for p in ctx.find(suffix=".json"):
        if p.name in ("truth.json", "manifest.json", "report_manifest.json", "run.json"):
            continue
        try:
            d = read_json(p)
        except (ValueError, OSError):
            continue
        if isinstance(d, dict) and "mirror_plane" in d and "axis" in d and "rms_m" in d:
            out.append((p, d))
    order = {"physical": 0, "paper": 1}
    return sorted(out, key=lambda pd_: (order.get(pd_[1].get("model"), 2), str(pd_[0])))


def _params(d: dict) -> np.ndarray:
    ax = d["axis"]
    return np.array(list(d["mirror_plane"]) + [ax["py"], ax["pz"], ax["fi"], ax["ka"]], dtype=float)


def _param_cell(name: str, v: float, unit_angle: bool) -> str:
    if name in ANGLES and unit_angle:
        return f"{math.degrees(v):.4f}°"
    if name in ("d", "py", "pz"):
        return f"{v * 1000:.2f} mm"
    return f"{v:.6f}"


def _truth_stations(path: Path) -> dict[str, np.ndarray]:
    d = read_json(path)
    st = d.get("stations") if isinstance(d, dict) else None
    out = {}
    for name, s in (st or {}).items():
        tb = s.get("pose_tait_bryan") if isinstance(s, dict) else None
        if isinstance(tb, list) and len(tb) == 6:
            out[name] = np.asarray(tb[:3], dtype=float)
    return out


def _truth_params(ctx: Context) -> tuple[Path, np.ndarray] | None:
    for p in ctx.find(name="truth.json"):
        try:
            d = read_json(p)
        except (ValueError, OSError):
            continue
        src = d.get("calibration", d) if isinstance(d, dict) else None
        if isinstance(src, dict) and "mirror_plane" in src and "axis" in src:
            try:
                return p, _params(src)
            except (KeyError, TypeError, ValueError):
                continue
    return None


def _one(ctx: Context, path: Path, d: dict, sec: Section, truth) -> str:
    parts = [f"<h3>{H.esc(d.get('model', '?'))} model — {H.esc(ctx.rel(path))}</h3>"]
    p = _params(d)
    if truth is not None and np.dot(p[:3], truth[1][:3]) < 0:  # [n d] and [-n -d] are the same plane
        truth = (truth[0], np.r_[-truth[1][:4], truth[1][4:]])
    cov = np.asarray(d.get("covariance") or [], dtype=float)
    if cov.ndim == 2 and cov.shape[0] == cov.shape[1] > 8:  # with encoder harmonics (issue 17): 8 + 2K
        cov = cov[:8, :8]
    sig = np.sqrt(np.clip(np.diag(cov), 0, None)) if cov.shape == (8, 8) else np.full(8, np.nan)
    header = ["parameter", "estimate", "σ (covariance)"]
    if truth is not None:
        header += ["simulator truth", "estimate − truth"]
    rows = []
    for i, n in enumerate(NAMES):
        row = [n, _param_cell(n, p[i], True), "–" if not np.isfinite(sig[i]) else _param_cell(n, sig[i], True)]
        if truth is not None:
            row += [_param_cell(n, truth[1][i], True), _param_cell(n, p[i] - truth[1][i], True)]
        rows.append(row)
    parts.append(H.table(header, rows, caption="Mirror plane (a, b, c, d) in the mirror frame and axis "
                         "(py, pz, fi, ka); px = om = 0 by gauge"))
    summary = [("RMS of residuals", H.mm(d.get("rms_m"), 2)), ("correspondences", d.get("n_correspondences")),
               ("iterations", d.get("iterations")), ("converged", d.get("converged")),
               ("residual / robust kernel", f"{d.get('residual', '–')} / {d.get('robust', '–')}"),
               ("initial normal azimuth", "–" if d.get("initial_azimuth_deg") is None
                else f"{d['initial_azimuth_deg']:.2f}°"),
               ("solve time", "–" if d.get("seconds") is None else f"{d['seconds']:.2f} s"),
               ("encoder harmonics a1 b1 a2 b2 …", " ".join(f"{v:.4f}°" for v in d.get("encoder_harmonics_deg") or [])
                or "none")]
    eff = d.get("harmonics_effect") or {}
    if eff.get("rms_with_m") is not None and eff.get("rms_without_m") is not None:
        summary.append(("residual RMS with / without the harmonics",
                        f"{H.mm(eff['rms_with_m'], 2)} / {H.mm(eff['rms_without_m'], 2)} (mirror and poses held; "
                        f"the harmonics move the points {H.mm(eff.get('moved_rms_m'), 2)} RMS, "
                        f"{H.mm(eff.get('moved_max_m'), 2)} at most)"))
    parts.append(H.kv_table(summary))
    st = d.get("stations") or {}
    tst = _truth_stations(truth[0]) if truth is not None else {}
    if st:
        rows = []
        for name, s in st.items():
            tb = s.get("pose_tait_bryan") or [math.nan] * 6
            row = [name, s.get("role", "–"), *(f"{v:.4f}" for v in tb[:3]),
                   *(f"{math.degrees(v):.3f}" for v in tb[3:6]), H.mm(s.get("rms_m"), 2),
                   s.get("n_correspondences", "–")]
            if tst:
                row.append(H.mm(float(np.linalg.norm(np.asarray(tb[:3]) - tst[name])), 1) if name in tst else "–")
            rows.append(row)
        parts.append(H.table(["station", "role", "px (m)", "py (m)", "pz (m)", "om (°)", "fi (°)", "ka (°)",
                              "RMS", "corr."] + (["|position − truth|"] if tst else []), rows,
                             caption="Station poses (Livox → world); validation stations are registered "
                                     "with the calibration fixed (eq. 3)"))
    stem = path.stem + "_" + str(d.get("model", "model"))
    if cov.shape == (8, 8) and np.all(np.isfinite(cov)) and np.all(sig > 0):
        corr = cov / np.outer(sig, sig)
        fig, ax = F.new_figure(4.8, 4.0)
        im = ax.imshow(corr, vmin=-1, vmax=1, cmap="RdBu_r")
        ax.set_xticks(range(8), NAMES)
        ax.set_yticks(range(8), NAMES)
        for i in range(8):
            for j in range(8):
                ax.text(j, i, f"{corr[i, j]:.2f}", ha="center", va="center", fontsize=6)
        fig.colorbar(im, ax=ax, shrink=0.8)
        ax.set_title("Parameter correlation (from the covariance)", fontsize=10)
        f = F.save_png(fig, ctx.fig(f"calib_corr_{stem}"))
        parts.append(ctx.figure(f, "Correlation of the calibration parameters"))
        sec.figures.append(f)
    hist = [h for h in d.get("history") or [] if isinstance(h, dict) and "rms_m" in h]
    if hist:
        fig, (ax1, ax2) = F.new_figure(7.0, 3.0, ncols=2)
        stages = sorted({h.get("stage", "calibration") for h in hist})
        for s in stages:
            hs = [h for h in hist if h.get("stage", "calibration") == s]
            x = np.arange(len(hs))
            ax1.plot(x, [h["rms_m"] * 1000 for h in hs], marker=".", label=s)
            ax2.plot(x, [h.get("n_correspondences", np.nan) for h in hs], marker=".", label=s)
        ax1.set_xlabel("iteration")
        ax1.set_ylabel("RMS (mm)")
        ax1.set_yscale("log")
        ax2.set_xlabel("iteration")
        ax2.set_ylabel("correspondences")
        ax1.legend(fontsize=6)
        f = F.save_png(fig, ctx.fig(f"calib_history_{stem}"))
        parts.append(ctx.figure(f, "Convergence: RMS and correspondences per iteration"))
        sec.figures.append(f)
    parts.append(_residuals(ctx, path, stem, sec))
    parts.append(stage_figures(ctx, path.parent, sec))
    return "".join(parts)


def _residuals(ctx: Context, path: Path, stem: str, sec: Section) -> str:
    import pandas as pd

    tables = [p for p in path.parent.iterdir() if "residual" in p.name and p.suffix in (".parquet", ".csv")]
    # A residual table names its model or its calibration file when several share a folder.
    model = stem.rsplit("_", 1)[-1]
    named = [t for t in tables if model in t.name or path.stem in t.name]
    if named or any(m in t.name for t in tables for m in ("physical", "paper")):
        tables = named
    parts = []
    for t in sorted(tables):
        df = pd.read_parquet(t) if t.suffix == ".parquet" else pd.read_csv(t)
        sec.artefacts.append(t)
        value = next((c for c in ("residual_m", "residual", "distance_m", "distance") if c in df.columns), None)
        if value is None:
            continue
        group = next((c for c in ("station", "name") if c in df.columns), None)
        fig, ax = F.new_figure()
        groups = df.groupby(group)[value] if group else [("all", df[value])]
        for name, v in groups:
            v = np.asarray(v, dtype=float) * 1000
            v = v[np.isfinite(v)]
            if v.size:
                lim = np.percentile(np.abs(v), 99.5)
                ax.hist(v, bins=80, range=(-lim if v.min() < 0 else 0, lim), histtype="step", label=str(name))
        ax.set_xlabel("signed point-to-plane residual (mm)" if v.min() < 0 else "residual (mm)")
        ax.set_ylabel("correspondences")
        ax.legend(fontsize=7)
        ax.set_title(f"Residuals per station ({t.name})", fontsize=10)
        f = F.save_png(fig, ctx.fig(f"calib_residuals_{stem}_{t.stem}"))
        parts.append(ctx.figure(f, f"Residual histograms ({ctx.rel(t)})"))
        sec.figures.append(f)
    return "".join(parts)


def _models(ctx: Context, cals: list[tuple[Path, dict]]) -> str:
    """Physical vs paper model on the same stations, when both were fitted."""
    by_model = {}
    for p, d in cals:
        by_model.setdefault(d.get("model"), (p, d))
    if not {"physical", "paper"} <= set(by_model):
        return ""
    ph, pa = by_model["physical"][1], by_model["paper"][1]
    rows = [["all calibration stations", H.mm(ph.get("rms_m"), 2), H.mm(pa.get("rms_m"), 2),
             "–" if not (ph.get("rms_m") and pa.get("rms_m")) else f"{pa['rms_m'] / ph['rms_m']:.2f}"]]
    for name, s in (ph.get("stations") or {}).items():
        o = (pa.get("stations") or {}).get(name)
        if o is None:
            continue
        r = "–" if not (s.get("rms_m") and o.get("rms_m")) else f"{o['rms_m'] / s['rms_m']:.2f}"
        rows.append([f"{name} ({s.get('role', '?')})", H.mm(s.get("rms_m"), 2), H.mm(o.get("rms_m"), 2), r])
    better = "physical" if (ph.get("rms_m") or math.inf) <= (pa.get("rms_m") or math.inf) else "paper"
    return ("<h3>Physical model vs the paper's eq. 11</h3>"
            + H.table(["stations", "RMS physical", "RMS paper (eq. 11)", "paper / physical"], rows,
                      caption=f"Same data fitted with both mirror models; lower RMS here: {better}"))


def tls_cloud(ctx: Context, cal_path: Path) -> Path | None:
    """The TLS ground-truth cloud behind a calibration: its stage record's ``ground_truth``
    input, else a run input named like one (``gt.*``, ``*tls*``)."""
    rec = ctx.stage_inputs(cal_path.parent)
    cands = [p for k, p in rec.items() if "ground_truth" in k or "reference" in k]
    cands += [p for p in ctx.run_inputs if p.suffix.lower() in (".pcd", ".ply", ".las", ".laz", ".e57")
              and (p.name.lower().startswith("gt.") or "tls" in p.name.lower())]
    return next((p for p in cands if p.is_file()), None)


def station_layout(ctx: Context, sec: Section, cal_path: Path, d: dict, max_points: int = 150_000) -> str:
    """Fig. 3-like top view: the stations (position, optical axis) over the TLS cloud."""
    from toolkit.geometry.tait_bryan import pose_from_tait_bryan
    from toolkit.io.clouds import read_cloud

    st = {n: s for n, s in (d.get("stations") or {}).items() if isinstance(s, dict)
          and isinstance(s.get("pose_tait_bryan"), list) and len(s["pose_tait_bryan"]) == 6}
    gt = tls_cloud(ctx, cal_path)
    if not st or gt is None:
        return ""
    xyz = read_cloud(gt).xyz
    sec.inputs.append(gt)
    from reports.render3d import subsample
    from reports.sections.maps import ceiling_mask

    below = np.flatnonzero(ceiling_mask(xyz[:, 2]))  # a top view through the ceiling shows nothing
    keep = below[subsample(len(below), max_points)]
    fig, ax = F.new_figure(6.8, 5.4)
    sc = ax.scatter(xyz[keep, 0], xyz[keep, 1], c=xyz[keep, 2], s=0.2, cmap="Greys_r", lw=0, rasterized=True)
    fig.colorbar(sc, ax=ax, label="TLS point height z (m)", shrink=0.8)
    roles = {"calibration": F.BLUE, "validation": F.RED}
    counts: dict[str, int] = {}
    span = float(np.ptp(xyz[keep, :2], axis=0).max()) if len(keep) else 1.0
    for name, s in st.items():
        T = pose_from_tait_bryan(np.asarray(s["pose_tait_bryan"], dtype=float))
        role = s.get("role", "station")
        counts[role] = counts.get(role, 0) + 1
        c = roles.get(role, "k")
        p, a = T[:3, 3], T[:3, 0]  # position and the Livox optical axis (X) in the world
        ax.plot(p[0], p[1], "o", color=c, ms=6, mec="white", zorder=4)
        ax.annotate("", (p[0] + a[0] * span * 0.06, p[1] + a[1] * span * 0.06), (p[0], p[1]),
                    arrowprops={"arrowstyle": "->", "color": c, "lw": 1.2}, zorder=4)
        ax.annotate(f" {name}", (p[0], p[1]), color=c, fontsize=8, zorder=5)
    for role, c in roles.items():
        if role in counts:
            ax.plot([], [], "o", color=c, label=f"{role} stations ({counts[role]})")
    pos = np.array([s["pose_tait_bryan"][:2] for s in st.values()], dtype=float)
    lo, hi = pos.min(axis=0) - 8.0, pos.max(axis=0) + 8.0  # the stations and their surroundings
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(fontsize=7, loc="upper right")
    ax.set_title("Station layout over the TLS cloud (Fig. 3-like, top view)", fontsize=9)
    f = F.save_png(fig, ctx.fig(f"calib_layout_{cal_path.stem}"))
    sec.figures.append(f)
    roles_text = ", ".join(f"{n} {r}" for r, n in counts.items())
    return ctx.figure(f, f"Station layout (Fig. 3-like): {len(st)} stations ({roles_text}) at their estimated poses, "
                         f"arrows along the Livox optical axis, over {len(keep):,} of the {len(xyz):,} points of "
                         f"the TLS cloud {gt.name} ({len(xyz) - len(below):,} ceiling points left out)")


def build(ctx: Context) -> Section | None:
    cals = find_calibrations(ctx)
    if not cals:
        return None
    sec = Section("calibration", "", "")
    truth = _truth_params(ctx)
    parts = []
    if truth is not None:
        sec.artefacts.append(truth[0])
        parts.append(H.note(f"Simulator truth from {ctx.rel(truth[0])}: the estimates below are graded against it."))
    parts.append(station_layout(ctx, sec, cals[0][0], cals[0][1]))
    for p, d in cals:
        sec.artefacts.append(p)
        parts.append(_one(ctx, p, d, sec, truth))
    parts.append(_models(ctx, cals))
    sec.html = "".join(parts)
    return sec
