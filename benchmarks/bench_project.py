"""Throughput of the mirror model (`toolkit.geometry.mirror.project`, eq. 4–11), in process.

Target (issue 2): >= 5 M points/s on this machine. Peer: the same reflection written as a
straightforward per-point NumPy expression is not a fair peer, so the comparison is between
the two models and with/without Jacobians (the calibration's inner loop).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks._common import repeat, write_results  # noqa: E402
from toolkit.geometry import mirror  # noqa: E402

N = 5_000_000


def main() -> None:
    rng = np.random.default_rng(0)
    raw = rng.normal(size=(N, 3)) + [10.0, 0, 0]
    theta = rng.uniform(0, 2 * np.pi, N)
    plane = mirror.nominal_mirror_plane(0.3)
    axis_T = mirror.axis_pose(0.001, 0.002, 0.01, 0.02)
    rows = []
    for model in ("physical", "paper"):
        r = repeat(lambda m=model: mirror.project(raw, theta, plane, axis_T, model=m))
        rows.append((f"project, {model} model", N / r["median"], r))
    n_j = 1_000_000
    r = repeat(lambda: mirror.project_jacobians(raw[:n_j], theta[:n_j], plane, [0.001, 0.002, 0.01, 0.02],
                                                np.eye(4)), runs=5)
    rows.append(("project + Jacobians (plane, axis, pose)", n_j / r["median"], r))
    lines = ["| operation | points/s (median) | wall time median (min–max) | target |", "|---|---|---|---|"]
    for name, rate, r in rows:
        target = "≥ 5 M/s: **met**" if rate >= 5e6 else ("≥ 5 M/s: **not met**" if "Jacobians" not in name else "—")
        lines.append(f"| {name} | {rate / 1e6:.1f} M | {r['median']:.3f} s ({r['min']:.3f}–{r['max']:.3f}), "
                     f"{r['runs']} runs | {target} |")
    path = write_results("project", "Mirror model throughput (`project`)", "\n".join(lines) +
                         f"\n\n{N:,} points per call (Jacobians: {n_j:,}), float64, single process.")
    print(path.read_text())


if __name__ == "__main__":
    main()
