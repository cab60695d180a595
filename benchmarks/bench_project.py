"""Throughput of the mirror model (`toolkit.geometry.mirror.project`, eq. 4–11), in process, against peers.

Target (issue 2): `project` ≥ 5 M points/s on this machine. Peers, alternated run by run with ours on
the same 5 M points (float64):
- the paper's method written the straightforward way in NumPy: for every point a 4×4 matrix
  M(θ) = M_cal·Rx(θ) from its encoder angle, inverted, the plane [n d]·M(θ)⁻¹ (eq. 7–9), then the
  hit point P_int = t·b with t = −d/(n·b) (eq. 6) and the reflected ray to the measured length
  (eq. 10–11), all as whole-array `np.einsum` / `np.linalg.inv` calls without our cache-sized
  blocking; once with the physical sign and once with eq. 11 as printed (`paper` model);
- Open3D's tensor library (`open3d.core`, CPU) doing the same reflection across the rotated plane,
  P = p − 2(n_θ·p + d_θ)·n_θ, on whole tensors (numpy → tensor → numpy included);
- a per-point Python loop (the same 4×4 algebra, one point at a time) on a 20 000-point subset:
  what a first script looks like.
Every peer's output is compared with ours (max abs difference), so all compute the same thing.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks._common import (  # noqa: E402
    LOAD_AT_START,
    behind_section,
    fmt_time,
    interleave,
    repeat,
    targets_table,
    write_results,
)
from toolkit.geometry import mirror  # noqa: E402

N = int(os.environ.get("BENCH_PROJECT_N", 5_000_000))
N_LOOP = 20_000
RUNS = 5
TARGET = 5e6


def rx4(theta: np.ndarray) -> np.ndarray:
    """(N,4,4) homogeneous rotations about X."""
    c, s = np.cos(theta), np.sin(theta)
    R = np.zeros((theta.shape[0], 4, 4))
    R[:, 0, 0] = 1.0
    R[:, 1, 1], R[:, 1, 2], R[:, 2, 1], R[:, 2, 2] = c, -s, s, c
    R[:, 3, 3] = 1.0
    return R


def paper_method_numpy(raw: np.ndarray, theta: np.ndarray, plane: np.ndarray, axis_T: np.ndarray,
                       model: str = "physical") -> np.ndarray:
    """Eq. 4–11 per point with whole-array NumPy: a 4×4 matrix per point, inverted, no blocking."""
    M = np.einsum("ij,njk->nik", axis_T, rx4(theta))  # eq. 7–8: M(θ) = M_cal · Rx(θ)
    Minv = np.linalg.inv(M)
    del M
    pl = np.einsum("j,njk->nk", plane, Minv)  # eq. 9: [n d]_θ = [n d] · M(θ)⁻¹
    del Minv
    n, d = pl[:, :3], pl[:, 3]
    L = np.linalg.norm(raw, axis=1)
    b = raw / L[:, None]  # eq. 4–5: unit ray, measured length
    bn = np.einsum("ij,ij->i", b, n)
    t = -d / bn  # eq. 6
    P_int = t[:, None] * b
    if model == "physical":
        r = b - 2.0 * bn[:, None] * n
        return P_int + r * (L - t)[:, None]
    r_d = 2.0 * bn[:, None] * n - b  # eq. 10–11 as printed
    return -(P_int + r_d * (L - np.linalg.norm(P_int, axis=1))[:, None])


def python_loop(raw: np.ndarray, theta: np.ndarray, plane: np.ndarray, axis_T: np.ndarray) -> np.ndarray:
    """The same algebra one point at a time (physical model)."""
    out = np.empty_like(raw)
    for i in range(raw.shape[0]):
        c, s = np.cos(theta[i]), np.sin(theta[i])
        Rx = np.array([[1.0, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])
        pl = plane @ np.linalg.inv(axis_T @ Rx)
        n, d = pl[:3], pl[3]
        p = raw[i]
        L = np.linalg.norm(p)
        b = p / L
        t = -d / (n @ b)
        r = b - 2.0 * (b @ n) * n
        out[i] = t * b + r * (L - t)
    return out


def open3d_tensor(raw: np.ndarray, theta: np.ndarray, plane: np.ndarray, axis_T: np.ndarray) -> np.ndarray:
    """Reflection across the rotated mirror plane with open3d.core tensors (CPU), whole arrays."""
    import open3d.core as o3c

    def k(v: float):  # a float64 scalar tensor: Open3D rounds Python-float operands to float32
        return o3c.Tensor(np.array([v], dtype=np.float64))

    P = o3c.Tensor.from_numpy(raw)
    th = o3c.Tensor.from_numpy(theta.reshape(-1, 1))
    c, s = th.cos(), th.sin()
    n0 = plane[:3]
    n_rot = o3c.concatenate([o3c.Tensor.ones(c.shape, o3c.float64) * k(n0[0]),
                             c * k(n0[1]) - s * k(n0[2]),
                             s * k(n0[1]) + c * k(n0[2])], axis=1)  # Rx(θ)·n
    n = n_rot @ o3c.Tensor.from_numpy(np.ascontiguousarray(axis_T[:3, :3].T))  # R_cal·Rx(θ)·n
    d = k(plane[3]) - n @ o3c.Tensor.from_numpy(np.ascontiguousarray(axis_T[:3, 3:4]))  # (N,1)
    e = (n * P).sum(dim=[1], keepdim=True) + d
    return (P - n * (e * k(2.0))).numpy()


def model_of(name: str) -> str:
    return "paper" if name.endswith(("paper model", ", paper")) else "physical"


def main() -> None:
    rng = np.random.default_rng(0)
    raw = rng.normal(size=(N, 3)) + [10.0, 0, 0]
    theta = rng.uniform(0, 2 * np.pi, N)
    plane = mirror.nominal_mirror_plane(0.3)
    axis_T = mirror.axis_pose(0.001, 0.002, 0.01, 0.02)
    small = slice(0, N_LOOP)

    fns = {
        "ours: project, physical model": lambda: mirror.project(raw, theta, plane, axis_T, model="physical"),
        "ours: project, paper model": lambda: mirror.project(raw, theta, plane, axis_T, model="paper"),
        "peer: eq. 4–11 in NumPy, 4×4 per point (einsum + inv), physical":
            lambda: paper_method_numpy(raw, theta, plane, axis_T, "physical"),
        "peer: eq. 4–11 in NumPy, 4×4 per point (einsum + inv), paper":
            lambda: paper_method_numpy(raw, theta, plane, axis_T, "paper"),
        "peer: Open3D open3d.core tensors (CPU), physical reflection":
            lambda: open3d_tensor(raw, theta, plane, axis_T),
        f"peer: per-point Python loop, physical ({N_LOOP:,} points)":
            lambda: python_loop(raw[small], theta[small], plane, axis_T),
    }
    stats = interleave(fns, runs=RUNS, warmup=1)
    # Equality of outputs: every peer against ours on the same points.
    ours = {m: mirror.project(raw, theta, plane, axis_T, model=m) for m in ("physical", "paper")}
    diffs = {}
    for name, fn in fns.items():
        model = model_of(name)
        out = fn()
        ref = ours[model][small] if "Python loop" in name else ours[model]
        diffs[name] = float(np.nanmax(np.abs(out - ref)))
    del ours

    n_j = 1_000_000
    jac = repeat(lambda: mirror.project_jacobians(raw[:n_j], theta[:n_j], plane, [0.001, 0.002, 0.01, 0.02],
                                                  np.eye(4)), runs=RUNS)

    def npts(name: str) -> int:
        return N_LOOP if "Python loop" in name else N

    lines = ["| implementation | points/s (median wall) | wall time median (min–max), runs | CPU s (median; of it kernel) "
             "| points per CPU-s | ours / peer speed | max abs diff vs ours |", "|---|---|---|---|---|---|---|"]
    rates = {}
    for name, r in stats.items():
        rate = npts(name) / r["median"]
        rates[name] = rate
        model = model_of(name)
        base = stats[f"ours: project, {model} model"]
        ours_rate = N / base["median"]
        ratio = "1.00× (ours)" if name.startswith("ours") else f"{ours_rate / rate:.2f}×"
        lines.append(f"| {name} | {rate / 1e6:.2f} M | {fmt_time(r)}, {r['runs']} | {r['cpu']:.2f}; {r['sys']:.2f} | "
                     f"{npts(name) / r['cpu'] / 1e6:.2f} M | {ratio} | {diffs[name]:.1e} m |")
    lines.append(f"| ours: project + Jacobians (plane, axis, pose), {n_j:,} points (no peer) | "
                 f"{n_j / jac['median'] / 1e6:.2f} M | {fmt_time(jac)}, {jac['runs']} | {jac['cpu']:.2f}; {jac['sys']:.2f} | "
                 f"{n_j / jac['cpu'] / 1e6:.2f} M | — | — |")

    phys = rates["ours: project, physical model"]
    paper = rates["ours: project, paper model"]
    o3d_name = "peer: Open3D open3d.core tensors (CPU), physical reflection"
    einsum_name = "peer: eq. 4–11 in NumPy, 4×4 per point (einsum + inv), physical"
    targets = targets_table([
        (2, "`project` ≥ 5 M points/s in process (physical model, the default)", f"{phys / 1e6:.2f} M points/s",
         phys >= TARGET),
        (2, "the same with `--model paper` (eq. 11 as printed)", f"{paper / 1e6:.2f} M points/s", paper >= TARGET),
    ])
    behind = []
    for name in (o3d_name, einsum_name):
        if rates[name] > phys:
            behind.append(f"project (physical): {name.removeprefix('peer: ')} runs {rates[name] / 1e6:.2f} M points/s, "
                          f"{rates[name] / phys:.2f}× ours.")
    fastest = N / stats["ours: project, physical model"]["min"]
    if phys < TARGET:
        load = max(os.getloadavg()[0], LOAD_AT_START[0])
        behind.append(f"project (physical): {phys / 1e6:.2f} M points/s, below the 5 M/s target, measured at load "
                      f"{load:.1f} on {os.cpu_count()} cores" + (" — other jobs held the cores, and on this VM the "
                      "CPU time per call grows with the load too; the ratios to the peers, alternated run by run, "
                      "are the comparable figures" if load > (os.cpu_count() or 1) else "")
                      + f"; the fastest of the {RUNS} runs reached {fastest / 1e6:.2f} M points/s.")
    if paper < TARGET:
        behind.append(f"project (paper model): {paper / 1e6:.2f} M points/s, below the 5 M/s target — eq. 11 needs the "
                      "ray's length, a division and a norm per point on top of the reflection; the physical "
                      "model (the default) is a single reflection.")
    body = ("\n".join(lines) + f"\n\n{N:,} raw points at random encoder angles per call (the Python loop: the first "
            f"{N_LOOP:,}), float64, one process; all rows alternated run by run, {RUNS} timed rounds after one "
            "warm-up round. 'ours / peer speed' > 1 means ours is faster. Max abs diff: the peer's output against "
            "ours on the same points (same model), so every row computes the same thing. Open3D rounds "
            "Python-float operands of tensor arithmetic to float32 (1e-6 m here at 10 m), so the peer passes its "
            "constants as float64 tensors.\n\n"
            + targets + "\n\n" + behind_section(behind))
    path = write_results("project", "Mirror model throughput (`project`) against peers", body)
    print(path.read_text())


if __name__ == "__main__":
    main()
