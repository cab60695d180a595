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
from toolkit.io.trajectory import read_tum as read_trajectory


def read_tum(path: Path) -> np.ndarray:
    """TUM rows ``t x y z qx qy qz qw`` through the project's one TUM reader."""
    return read_trajectory(path).to_tum_array()


def _graph_rows(g: dict) -> list[tuple[str, object]]:
    """Summary rows of graph.json: nodes, factors by type, NDT candidates, optimiser."""
    rows: list[tuple[str, object]] = []
    nodes = g.get("nodes")
    if isinstance(nodes, list):
        rows.append(("nodes (submaps)", len(nodes)))
    factors = g.get("factors")
    if isinstance(factors, dict):
        rows += [(f"factors: {k}", v) for k, v in factors.items()]
    elif isinstance(factors, list):
        kinds: dict[str, int] = {}
        for f in factors:
            if isinstance(f, dict):
                k = str(f.get("type") or f.get("kind") or "?")
                kinds[k] = kinds.get(k, 0) + 1
        rows += [(f"factors: {k}", n) for k, n in sorted(kinds.items())]
    ndt = g.get("ndt")
    if isinstance(ndt, dict):
        rows.append(("NDT candidates", ndt.get("candidates")))
        for key in ("accepted", "rejected"):
            items = ndt.get(key) or []
            kinds: dict[str, int] = {}
            for m in items:
                kinds[str(m.get("kind", "?"))] = kinds.get(str(m.get("kind", "?")), 0) + 1
            rows.append((f"NDT {key}", f"{len(items)} (" + ", ".join(f"{k}: {n}" for k, n in sorted(kinds.items()))
                         + ")" if items else "0"))
    for key in ("optimizer", "seconds"):
        if isinstance(g.get(key), dict):
            rows += [(f"{key}: {k}", v) for k, v in H.flatten(g[key])]
    return rows


def _node_positions(g: dict) -> dict[int, list[float]]:
    pos = {}
    for i, n in enumerate(g.get("nodes") or []):
        if not isinstance(n, dict):
            continue
        p = n.get("position") or n.get("xyz")
        for key in ("optimized", "pose"):
            T = n.get(key)
            if p is None and isinstance(T, list) and len(T) == 4:
                p = [row[3] for row in T[:3]]
        if isinstance(p, list) and len(p) >= 2:
            pos[int(n.get("id", i))] = p
    return pos


def _edges(g: dict) -> list[tuple[int, int, bool, str]]:
    """(i, j, accepted, kind) of NDT candidates (graph.json's ``ndt``) or listed factors."""
    out = []
    ndt = g.get("ndt")
    if isinstance(ndt, dict):
        for key, ok in (("accepted", True), ("rejected", False)):
            for m in ndt.get(key) or []:
                if isinstance(m, dict) and isinstance(m.get("i"), int) and isinstance(m.get("j"), int):
                    out.append((m["i"], m["j"], ok, str(m.get("kind", "ndt"))))
    for f in g.get("factors") if isinstance(g.get("factors"), list) else []:
        if isinstance(f, dict):
            keys = f.get("keys") or [f.get("i"), f.get("j")]
            if isinstance(keys, list) and len(keys) == 2 and all(isinstance(k, int) for k in keys):
                out.append((keys[0], keys[1], bool(f.get("accepted", True)), str(f.get("type", "factor"))))
    return out


def _overlapping(g: dict) -> bool:
    """True when two drawn edges join the same pair of nodes (one line hides the other)."""
    pairs = [tuple(sorted((i, j))) for i, j, _, _ in _edges(g)]
    return len(pairs) != len(set(pairs))


def _rejected_table(g: dict) -> str:
    ndt = g.get("ndt")
    rej = [m for m in (ndt.get("rejected") or [])] if isinstance(ndt, dict) else []
    if not rej:
        return ""
    rows = [[m.get("i"), m.get("j"), m.get("kind", "–"), m.get("reason", "–"), m.get("fitness"),
             m.get("inlier_rmse")] for m in rej[:30]]
    return H.table(["i", "j", "kind", "reason", "fitness", "inlier RMSE (m)"], rows,
                   caption=f"Rejected NDT candidates (missing edges, as in Fig. 13){' — first 30' if len(rej) > 30 else ''}")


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
            parts.append(_rejected_table(g))
        if (folder / "trajectory_tum.txt").is_file():
            tr = read_tum(folder / "trajectory_tum.txt")
            sec.artefacts.append(folder / "trajectory_tum.txt")
            length = float(np.linalg.norm(np.diff(tr[:, 1:4], axis=0), axis=1).sum()) if len(tr) > 1 else 0.0
            parts.append(H.note(f"{len(tr):,} poses over {tr[-1, 0] - tr[0, 0]:.1f} s, path length {length:.1f} m."))
            fig, ax = F.new_figure(6.4, 4.6)
            if truth_a is not None:
                ax.plot(truth_a[:, 1], truth_a[:, 2], color=F.GREY, lw=2.5, alpha=0.6, label="truth")
            ax.plot(tr[:, 1], tr[:, 2], color=F.BLUE, lw=1.0, label="estimate")
            pos = _node_positions(g or {})
            drawn = {"ndt": 0, "loop": 0, "rejected": 0, "missing": 0}
            if pos:
                for i, j, ok, kind in _edges(g or {}):
                    if i not in pos or j not in pos:
                        drawn["missing"] += 1
                        continue
                    loop = kind.startswith("loop") or abs(i - j) > 3
                    drawn["rejected" if not ok else "loop" if loop else "ndt"] += 1
                    ax.plot([pos[i][0], pos[j][0]], [pos[i][1], pos[j][1]],
                            color=("g" if loop else "#999999") if ok else F.RED, lw=1.0 if loop else 0.6,
                            ls="-" if ok else ":", zorder=1 if ok else 2)
                xy = np.array([v[:2] for v in pos.values()], dtype=float)
                ax.plot(xy[:, 0], xy[:, 1], "o", ms=2.5, color="k", label=f"nodes ({len(pos)})", zorder=3)
            ax.set_aspect("equal", adjustable="datalim")
            ax.set_xlabel("x (m)")
            ax.set_ylabel("y (m)")
            ax.legend(fontsize=7)
            what = []
            if drawn["ndt"]:
                what.append(f"{drawn['ndt']} accepted NDT edges (grey)")
            if drawn["loop"]:
                what.append(f"{drawn['loop']} accepted loop closures (green)")
            if drawn["rejected"]:
                what.append(f"{drawn['rejected']} rejected candidates (red dotted)")
            title = ("Trajectory and factor graph (top view)" if pos else "Trajectory (top view; no graph in "
                     "this folder)")
            ax.set_title(title, fontsize=9)
            f = F.save_png(fig, ctx.fig(f"mapping_trajectory_{k}"))
            sec.figures.append(f)
            caption = (f"{'Estimated' if truth_a is None else 'Estimated (blue) and true (grey)'} trajectory "
                       f"({ctx.rel(folder / 'trajectory_tum.txt')}, {len(tr):,} poses)")
            if pos:
                caption += f"; {len(pos)} graph nodes" + ("; " + ", ".join(what) if what else "; no edges")
                if drawn["missing"]:
                    caption += f"; {drawn['missing']} edges join nodes without a position and are not drawn"
                caption += (". Edges that join the same pair of nodes overlap" if _overlapping(g or {}) else "")
            parts.append(ctx.figure(f, caption))
        parts.append(stage_figures(ctx, folder, sec))
    sec.html = "".join(parts)
    return sec
