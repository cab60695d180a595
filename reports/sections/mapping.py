"""Mapping section (paper §5, Fig. 13): factor graph summary and the estimated trajectory.

Artefacts: the mapping stage's ``graph.json`` and ``trajectory_tum.txt`` (TUM: t x y z qx qy qz
qw) in the same folder, plus a ``truth_tum.txt`` anywhere in the run (simulated data).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from reports import figures as F
from reports import html as H
from reports.sections import Context, Section, read_json, stage_figures


def read_tum(path: Path) -> np.ndarray:
    a = np.loadtxt(path, comments="#", ndmin=2)
    if a.shape[1] != 8:
        raise ValueError(f"{path}: expected 8 columns (TUM), got {a.shape[1]}")
    return a


def _graph_rows(g: dict) -> list[tuple[str, object]]:
    rows: list[tuple[str, object]] = []
    for key in ("nodes", "factors", "ndt", "loop_closures"):
        v = g.get(key)
        if isinstance(v, list):
            rows.append((key, len(v)))
            types: dict[str, int] = {}
            for item in v:
                if isinstance(item, dict):
                    t = item.get("type") or item.get("kind")
                    if t is not None:
                        status = item.get("accepted")
                        name = str(t) + ("" if status is None else (" (accepted)" if status else " (rejected)"))
                        types[name] = types.get(name, 0) + 1
            rows += [(f"{key}: {k}", n) for k, n in sorted(types.items())]
        elif isinstance(v, dict):
            rows += [(f"{key}.{k}", x) for k, x in H.flatten(v)]
    for k, v in g.items():
        if k not in ("nodes", "factors", "ndt", "loop_closures") and not isinstance(v, dict | list):
            rows.append((k, v))
    return rows


def _edges(g: dict):
    """(i, j, accepted, type) of the graph's between-node factors, when listed."""
    out = []
    for key in ("factors", "ndt"):
        for f in g.get(key) or []:
            if not isinstance(f, dict):
                continue
            keys = f.get("keys") or f.get("nodes") or [f.get("from", f.get("i")), f.get("to", f.get("j"))]
            if isinstance(keys, list) and len(keys) == 2 and all(isinstance(k, int) for k in keys):
                out.append((keys[0], keys[1], f.get("accepted", True), str(f.get("type", key))))
    return out


def build(ctx: Context) -> Section | None:
    graphs = ctx.find(name="graph.json")
    trajs = ctx.find(name="trajectory_tum.txt")
    if not graphs and not trajs:
        return None
    sec = Section("mapping", "", "")
    parts = []
    truth = ctx.find(name="truth_tum.txt")
    truth_a = read_tum(truth[0]) if truth else None
    if truth:
        sec.artefacts.append(truth[0])
    folders = sorted({p.parent for p in graphs + trajs})
    for k, folder in enumerate(folders):
        parts.append(f"<h3>{H.esc(ctx.rel(folder) or '.')}</h3>")
        g = None
        if (folder / "graph.json").is_file():
            g = read_json(folder / "graph.json")
            sec.artefacts.append(folder / "graph.json")
            parts.append(H.kv_table(_graph_rows(g), caption="Factor graph (graph.json)"))
        if (folder / "trajectory_tum.txt").is_file():
            tr = read_tum(folder / "trajectory_tum.txt")
            sec.artefacts.append(folder / "trajectory_tum.txt")
            length = float(np.linalg.norm(np.diff(tr[:, 1:4], axis=0), axis=1).sum()) if len(tr) > 1 else 0.0
            parts.append(H.note(f"{len(tr):,} poses over {tr[-1, 0] - tr[0, 0]:.1f} s, path length {length:.1f} m."))
            fig, ax = F.new_figure(6.4, 4.6)
            if truth_a is not None:
                ax.plot(truth_a[:, 1], truth_a[:, 2], color=F.GREY, lw=2.5, alpha=0.6, label="truth")
            ax.plot(tr[:, 1], tr[:, 2], color=F.BLUE, lw=1.0, label="estimate")
            nodes = [n for n in (g or {}).get("nodes") or [] if isinstance(n, dict)]
            pos = {}
            for i, n in enumerate(nodes):
                p = n.get("position") or n.get("t") or n.get("xyz")
                if p is None and isinstance(n.get("pose"), list) and len(n["pose"]) == 4:
                    p = [row[3] for row in n["pose"][:3]]
                if isinstance(p, list) and len(p) >= 2:
                    pos[n.get("id", i)] = p
            if pos:
                xy = np.array([v[:2] for v in pos.values()], dtype=float)
                ax.plot(xy[:, 0], xy[:, 1], "o", ms=3, color="k", label="nodes")
                for i, j, ok, _t in _edges(g or {}):
                    if i in pos and j in pos and abs(i - j) > 1:
                        ax.plot([pos[i][0], pos[j][0]], [pos[i][1], pos[j][1]], color="g" if ok else F.RED,
                                lw=0.8, ls="-" if ok else ":")
            ax.set_aspect("equal", adjustable="datalim")
            ax.set_xlabel("x (m)")
            ax.set_ylabel("y (m)")
            ax.legend(fontsize=7)
            ax.set_title("Trajectory (top view); green/red: accepted/rejected loop closures", fontsize=9)
            f = F.save_png(fig, ctx.fig(f"mapping_trajectory_{k}"))
            sec.figures.append(f)
            parts.append(ctx.figure(f, f"Estimated trajectory ({ctx.rel(folder / 'trajectory_tum.txt')})"))
        parts.append(stage_figures(ctx, folder, sec))
    sec.html = "".join(parts)
    return sec
