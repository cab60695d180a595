"""Cloud-to-cloud distance speed and agreement: ours against CloudCompare, SciPy and Open3D.

Clouds: a 40 × 20 × 8 m room (six walls, 1 cm noise); reference 5 M points, compared 1 M
points (2 cm noise) of which 2 % are outliers far from any surface (inside the room, ≥ 1 m from
every wall: 1–4 m from the nearest surface). Outliers tens of metres outside the room were tried
first: one exact CloudCompare run had not finished after 18 min on this (shared, heavily loaded)
machine, so they are left out. Peers, side by side in one run:
- CloudCompare CLI ``-C2C_DIST`` (wall time of the headless command, loading the two PLY files
  and saving the compared cloud with its distances included, like our command writes its
  outputs; CloudCompare's own reported computation time is listed too), with and without
  ``-MAX_DIST``;
- SciPy ``cKDTree`` with its defaults (balanced build, one worker) — the straightforward code;
- Open3D ``PointCloud.compute_point_cloud_distance``;
- ours, ``toolkit.evaluation.c2c.c2c_distances`` in process, and ``mirrorlidar evaluate c2c`` as
  a command (reading the same PLY files and writing json + parquet + histograms).
Targets (issue 7): ≥ 3× faster than the CloudCompare CLI, no slower than Open3D.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from benchmarks._common import repeat, write_results  # noqa: E402
from toolkit.evaluation.c2c import c2c_distances  # noqa: E402
from toolkit.io.clouds import read_cloud, write_cloud  # noqa: E402

N_REF = 5_000_000
N_CMP = 1_000_000
OUTLIER_SHARE = 0.02
MAX_DIST = 1.0
ROOM = np.array([40.0, 20.0, 8.0])
RUNS = 5
CC_TIMEOUT = 900.0


def room_points(rng: np.random.Generator, n: int, sigma: float) -> np.ndarray:
    face = rng.integers(0, 6, n)
    uv = rng.uniform(0, 1, (n, 2))
    P = np.empty((n, 3))
    for a in range(3):
        m = face // 2 == a
        o = [i for i in range(3) if i != a]
        P[m, a] = (face[m] % 2) * ROOM[a]
        P[m, o[0]] = uv[m, 0] * ROOM[o[0]]
        P[m, o[1]] = uv[m, 1] * ROOM[o[1]]
    return P + rng.normal(0, sigma, (n, 3))


def clouds(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    ref = room_points(rng, N_REF, 0.01)
    cmp_ = room_points(rng, N_CMP, 0.02)
    k = int(OUTLIER_SHARE * N_CMP)
    idx = rng.choice(N_CMP, k, replace=False)
    cmp_[idx] = rng.uniform([1, 1, 1], ROOM - 1, (k, 3))  # inside the room, >= 1 m from every wall
    return ref, cmp_


def cloudcompare(cmp_path: Path, ref_path: Path, cwd: Path, max_dist: float | None, save: bool = False):
    exe = [shutil.which("xvfb-run"), "-a", shutil.which("CloudCompare"), "-SILENT", "-AUTO_SAVE", "OFF",
           "-C_EXPORT_FMT", "PLY", "-PLY_EXPORT_FMT", "BINARY_LE", "-O", str(cmp_path), "-O", str(ref_path),
           "-C2C_DIST"]
    if max_dist is not None:
        exe += ["-MAX_DIST", str(max_dist)]
    if save:
        exe += ["-SAVE_CLOUDS", "FILE", f"{cwd / 'cc_cmp.ply'} {cwd / 'cc_ref.ply'}"]
    t0 = time.perf_counter()
    try:
        out = subprocess.run(exe, cwd=cwd, check=True, capture_output=True, text=True, timeout=CC_TIMEOUT)
    except subprocess.TimeoutExpired:
        return float("inf"), float("nan"), ""
    wall = time.perf_counter() - t0
    comp = sum(float(x) for x in re.findall(r"\[(?:computeApproxDistances|ComputeDistances)\] Time: ([\d.]+) s",
                                            out.stdout))
    return wall, comp, out.stdout


def main() -> None:
    tmp = Path(tempfile.mkdtemp(prefix="bench_c2c_"))
    try:
        ref, cmp_ = clouds()
        ref_path, cmp_path = tmp / "ref.ply", tmp / "cmp.ply"
        write_cloud(ref_path, ref)
        write_cloud(cmp_path, cmp_)
        rows: list[tuple[str, dict, str]] = []

        def timed(name, fn, runs=RUNS, warmup=1, note=""):
            r = repeat(fn, runs=runs, warmup=warmup)
            rows.append((name, r, note))
            print(f"{name}: {r['median']:.2f} s", flush=True)
            return r

        ours = timed("ours: c2c_distances (exact)", lambda: c2c_distances(cmp_, ref, keep_points=False), warmup=0)
        ours_max = timed(f"ours: c2c_distances, max distance {MAX_DIST:g} m",
                         lambda: c2c_distances(cmp_, ref, max_distance=MAX_DIST, keep_points=False), warmup=0)
        cli = [str(ROOT / ".venv" / "bin" / "mirrorlidar"), "evaluate", "c2c", str(cmp_path), str(ref_path),
               "-o", str(tmp / "ours_out")]
        ours_cli = timed("ours: `mirrorlidar evaluate c2c` command (read PLY, write outputs)",
                         lambda: subprocess.run(cli, check=True, capture_output=True), warmup=0)
        ours_cli_max = timed(f"ours: `mirrorlidar evaluate c2c --max-distance {MAX_DIST:g}` command",
                             lambda: subprocess.run(cli + ["--max-distance", str(MAX_DIST)], check=True,
                                                    capture_output=True), warmup=0)
        import open3d as o3d
        from scipy.spatial import cKDTree

        def o3d_run():
            a = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cmp_))
            b = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(ref))
            return np.asarray(a.compute_point_cloud_distance(b))

        o3d_r = timed("Open3D compute_point_cloud_distance", o3d_run, warmup=0)
        timed("SciPy cKDTree, defaults (balanced build, 1 worker)", lambda: cKDTree(ref).query(cmp_)[0], runs=3,
              warmup=0, note="3 runs only (time budget)")
        have_cc = shutil.which("CloudCompare") and shutil.which("xvfb-run")
        cc_rows = {}
        cc_out = {}
        if have_cc:
            for label, md in (("exact", None), (f"max distance {MAX_DIST:g} m", MAX_DIST)):
                walls, comps = [], []
                for _ in range(RUNS):
                    w, c, _ = cloudcompare(cmp_path, ref_path, tmp, md, save=True)
                    if not np.isfinite(w):
                        print(f"CloudCompare {label}: no result within {CC_TIMEOUT:g} s", flush=True)
                        walls.append(w)
                        comps.append(c)
                        break
                    walls.append(w)
                    comps.append(c)
                    print(f"CloudCompare {label}: {w:.2f} s (compute {c:.2f} s)", flush=True)
                r = {"median": float(np.median(walls)), "min": min(walls), "max": max(walls), "runs": len(walls)}
                rows.append((f"CloudCompare CLI -C2C_DIST, {label}", r,
                             f"its own compute time {np.nanmedian(comps):.2f} s (median)"))
                cc_rows[label] = r
                if np.isfinite(walls[-1]):  # agreement with CloudCompare on these clouds (its last output)
                    cc_out[md] = read_cloud(tmp / "cc_cmp.ply")
        agree = []
        if have_cc:
            for md, cc in cc_out.items():
                key = next(k for k in cc.fields if "C2C" in k or "dist" in k.lower())
                ccd = np.asarray(cc.fields[key], dtype=float)
                res = c2c_distances(cmp_, ref, max_distance=md, keep_points=False)
                agree.append((md, res.statistics["mean"], ccd.mean(), res.statistics["std"], ccd.std(),
                              float(np.abs(res.distances - ccd).max())))
        # ----- table
        lines = ["| method | wall time median (min–max), runs | vs ours | note |", "|---|---|---|---|"]
        for name, r, note in rows:
            base = ours_max if "max" in name.lower() and "exact" not in name.lower() else ours
            if "command" in name or "CloudCompare" in name:
                base = ours_cli_max if ("max" in name.lower() and "exact" not in name.lower()) else ours_cli
            lines.append(f"| {name} | {r['median']:.2f} s ({r['min']:.2f}–{r['max']:.2f}), {r['runs']} | "
                         f"{r['median'] / base['median']:.2f}× | {note} |")
        verdict = []
        for label, r in cc_rows.items():
            mine = ours_cli if label == "exact" else ours_cli_max
            mine_ip = ours if label == "exact" else ours_max
            ratio = r["median"] / mine["median"]
            verdict.append(f"- CloudCompare CLI ({label}) / our command: **{ratio:.1f}×** "
                           f"({'met' if ratio >= 3 else 'not met'}: target ≥ 3×); in process ours takes "
                           f"{mine_ip['median']:.2f} s, {r['median'] / mine_ip['median']:.1f}× less than the CLI.")
        verdict.append(f"- Open3D / ours (exact, in process): **{o3d_r['median'] / ours['median']:.2f}×** "
                       f"({'met' if o3d_r['median'] >= ours['median'] else 'not met'}: target ≥ 1×).")
        agr = ["| max distance | mean ours | mean CloudCompare | std ours | std CloudCompare | max abs diff |",
               "|---|---|---|---|---|---|"]
        for md, m1, m2, s1, s2, dmax in agree:
            agr.append(f"| {md if md else '—'} | {m1:.7f} | {m2:.7f} | {s1:.7f} | {s2:.7f} | {dmax:.2e} |")
        body = (f"Load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores when done (shared machine; "
                f"all methods ran side by side under the same load). "
                f"Reference {N_REF:,} points, compared {N_CMP:,} points with {OUTLIER_SHARE:.0%} outliers far "
                f"from any surface (room {ROOM.tolist()} m).\n\n" + "\n".join(lines) + "\n\n" + "\n".join(verdict)
                + "\n\nAgreement with CloudCompare (its distances are float32):\n\n" + "\n".join(agr) + "\n")
        path = write_results("c2c", "Cloud-to-cloud distances (C2C), 1 M vs 5 M points", body)
        print(path.read_text())
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def interleaved(runs: int = RUNS) -> None:
    """Ours (exact, in process) and Open3D alternated run by run, so both see the same load on a
    shared machine; appends a section to results/c2c.md (``python bench_c2c.py --interleaved``)."""
    import open3d as o3d

    ref, cmp_ = clouds()
    t_ours, t_o3d = [], []
    for _ in range(runs):
        t0 = time.perf_counter()
        mine = c2c_distances(cmp_, ref, keep_points=False).distances
        t_ours.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        a = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cmp_))
        b = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(ref))
        theirs = np.asarray(a.compute_point_cloud_distance(b))
        t_o3d.append(time.perf_counter() - t0)
        print(f"ours {t_ours[-1]:.2f} s, Open3D {t_o3d[-1]:.2f} s", flush=True)
    mo, mt = float(np.median(t_ours)), float(np.median(t_o3d))
    text = (f"\n### Ours vs Open3D, alternated run by run ({runs} runs each, load average "
            f"{os.getloadavg()[0]:.1f}, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())})\n\n"
            f"| method | wall time median (min–max) |\n|---|---|\n"
            f"| ours: c2c_distances (exact) | {mo:.2f} s ({min(t_ours):.2f}–{max(t_ours):.2f}) |\n"
            f"| Open3D compute_point_cloud_distance | {mt:.2f} s ({min(t_o3d):.2f}–{max(t_o3d):.2f}) |\n\n"
            f"- Open3D / ours: **{mt / mo:.2f}×** ({'met' if mt >= mo else 'not met'}: target ≥ 1×); "
            f"max |ours − Open3D| = {float(np.abs(mine - theirs).max()):.1e} m.\n")
    if shutil.which("CloudCompare") and shutil.which("xvfb-run"):
        tmp = Path(tempfile.mkdtemp(prefix="bench_c2c_"))
        try:
            write_cloud(tmp / "ref.ply", ref)
            write_cloud(tmp / "cmp.ply", cmp_)
            cli = [str(ROOT / ".venv" / "bin" / "mirrorlidar"), "evaluate", "c2c", str(tmp / "cmp.ply"),
                   str(tmp / "ref.ply"), "--max-distance", str(MAX_DIST), "-o", str(tmp / "ours_out")]
            t_cli, t_cc = [], []
            for _ in range(runs):
                t0 = time.perf_counter()
                subprocess.run(cli, check=True, capture_output=True)
                t_cli.append(time.perf_counter() - t0)
                t_cc.append(cloudcompare(tmp / "cmp.ply", tmp / "ref.ply", tmp, MAX_DIST, save=True)[0])
                print(f"ours command {t_cli[-1]:.2f} s, CloudCompare {t_cc[-1]:.2f} s", flush=True)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        mc, mcc = float(np.median(t_cli)), float(np.median(t_cc))
        text += (f"\n### Our command vs the CloudCompare CLI with max distance {MAX_DIST:g} m, alternated "
                 f"({runs} runs each, load average {os.getloadavg()[0]:.1f})\n\n"
                 f"| method | wall time median (min–max) |\n|---|---|\n"
                 f"| ours: `mirrorlidar evaluate c2c --max-distance {MAX_DIST:g}` | {mc:.2f} s "
                 f"({min(t_cli):.2f}–{max(t_cli):.2f}) |\n"
                 f"| CloudCompare CLI -C2C_DIST -MAX_DIST {MAX_DIST:g} | {mcc:.2f} s ({min(t_cc):.2f}–{max(t_cc):.2f}) |\n\n"
                 f"- CloudCompare / ours: **{mcc / mc:.2f}×** ({'met' if mcc >= 3 * mc else 'not met'}: target ≥ 3×).\n")
    path = Path(__file__).parent / "results" / "c2c.md"
    with open(path, "a", encoding="utf-8") as fh:
        fh.write(text)
    print(text)


if __name__ == "__main__":
    if "--interleaved" in sys.argv[1:]:
        interleaved()
    else:
        main()
