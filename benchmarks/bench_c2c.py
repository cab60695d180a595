"""Cloud-to-cloud distance speed and agreement: ours against CloudCompare, SciPy and Open3D.

Clouds: a 40 × 20 × 8 m room (six walls, 1 cm noise); reference 5 M points, compared 1 M
points (2 cm noise) of which 2 % are outliers far from any surface (inside the room, ≥ 1 m from
every wall: 1–4 m from the nearest surface). Outliers tens of metres outside the room were tried
first: one exact CloudCompare run had not finished after 18 min on this (shared, heavily loaded)
machine, so they are left out. A second pair (issue 20): a 100 m × 100 m rolling surface of 5 M
reference points, 1 M compared points with 2 cm noise and 2 % outliers 5–50 m off it. Peers,
side by side in one run (per pair):
- CloudCompare CLI ``-C2C_DIST`` (wall time of the headless command, loading the two PLY files
  and saving the compared cloud with its distances included, like our command writes its
  outputs; CloudCompare's own reported computation time is listed too), with and without
  ``-MAX_DIST``;
- SciPy ``cKDTree`` with its defaults (balanced build, one worker) — the straightforward code;
- Open3D ``PointCloud.compute_point_cloud_distance``;
- ours, ``toolkit.evaluation.c2c.c2c_distances`` in process, and ``mirrorlidar evaluate c2c`` as
  a command (reading the same PLY files and writing json + parquet + histograms).
Targets (issue 7): ≥ 3× faster than the CloudCompare CLI, no slower than Open3D.
All methods alternate run by run (round robin, 5 rounds), so every ratio compares runs made under the same
load; reading the two PLY files in process is timed too, to show how much of a command is I/O.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from benchmarks._common import behind_section, fmt_time, interleave, targets_table, write_results  # noqa: E402
from toolkit.evaluation.c2c import SLABS_PER_THREAD, ReferenceSlabs, c2c_distances  # noqa: E402
from toolkit.io.clouds import read_cloud, write_cloud  # noqa: E402
from toolkit.parallel import local_workers  # noqa: E402

N_REF = 5_000_000
N_CMP = 1_000_000
OUTLIER_SHARE = 0.02
MAX_DIST = 1.0
ROOM = np.array([40.0, 20.0, 8.0])
SURFACE_SIDE = 100.0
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
    """The room pair (issue 7's benchmark)."""
    rng = np.random.default_rng(seed)
    ref = room_points(rng, N_REF, 0.01)
    cmp_ = room_points(rng, N_CMP, 0.02)
    k = int(OUTLIER_SHARE * N_CMP)
    idx = rng.choice(N_CMP, k, replace=False)
    cmp_[idx] = rng.uniform([1, 1, 1], ROOM - 1, (k, 3))  # inside the room, >= 1 m from every wall
    return ref, cmp_


def surface_clouds(seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Issue 20's pair: 5 M reference points on a 100 m x 100 m rolling surface, 1 M compared
    points with 2 cm noise, 2 % of them outliers 5-50 m off the surface (above or below)."""
    rng = np.random.default_rng(seed)

    def surf(n: int) -> np.ndarray:
        xy = rng.uniform(0, SURFACE_SIDE, (n, 2))
        return np.column_stack([xy, 0.5 * np.sin(xy[:, 0] / 7) + 0.3 * np.cos(xy[:, 1] / 5)])

    ref = surf(N_REF)
    cmp_ = surf(N_CMP)
    cmp_[:, 2] += rng.normal(0, 0.02, N_CMP)
    k = int(OUTLIER_SHARE * N_CMP)
    idx = rng.choice(N_CMP, k, replace=False)
    cmp_[idx, 2] += rng.uniform(5, 50, k) * rng.choice([-1, 1], k)
    return ref, cmp_


PAIRS = {"room": ("room 40 x 20 x 8 m, outliers 1-4 m inside the room", clouds),
         "surface": ("surface 100 x 100 m, outliers 5-50 m off it (issue 20)", surface_clouds)}


def cloudcompare(cmp_path: Path, ref_path: Path, cwd: Path, max_dist: float | None, tag: str = "cc"):
    """One headless CloudCompare C2C run; saves the compared cloud with its distances as <tag>_cmp.ply.
    Returns (wall s, CloudCompare's own compute s)."""
    exe = [shutil.which("xvfb-run"), "-a", shutil.which("CloudCompare"), "-SILENT", "-AUTO_SAVE", "OFF",
           "-C_EXPORT_FMT", "PLY", "-PLY_EXPORT_FMT", "BINARY_LE", "-O", str(cmp_path), "-O", str(ref_path),
           "-C2C_DIST"]
    if max_dist is not None:
        exe += ["-MAX_DIST", str(max_dist)]
    exe += ["-SAVE_CLOUDS", "FILE", f"{cwd / (tag + '_cmp.ply')} {cwd / (tag + '_ref.ply')}"]
    t0 = time.perf_counter()
    # Its own session: at the time-out the whole group (xvfb-run, Xvfb, CloudCompare) is killed;
    # subprocess.run's time-out killed xvfb-run only and left CloudCompare computing, orphaned.
    proc = subprocess.Popen(exe, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        stdout, stderr = proc.communicate(timeout=CC_TIMEOUT)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        return float("inf"), float("nan")
    if proc.returncode:
        raise subprocess.CalledProcessError(proc.returncode, exe, stdout, stderr)
    wall = time.perf_counter() - t0
    comp = sum(float(x) for x in re.findall(r"\[(?:computeApproxDistances|ComputeDistances)\] Time: ([\d.]+) s",
                                            stdout))
    return wall, comp


def run_pair(pair: str, tmp: Path, runs: int, cc_exact_runs: int, skip: set[str]) -> tuple[str, list, list[str]]:
    """One pair: (results section, targets rows, behind items)."""
    import open3d as o3d
    from scipy.spatial import cKDTree

    title, make = PAIRS[pair]
    tmp = tmp / pair
    tmp.mkdir()
    ref, cmp_ = make()
    ref_path, cmp_path = tmp / "ref.ply", tmp / "cmp.ply"
    write_cloud(ref_path, ref)
    write_cloud(cmp_path, cmp_)
    cli = [str(ROOT / ".venv" / "bin" / "mirrorlidar"), "evaluate", "c2c", str(cmp_path), str(ref_path),
           "-o", str(tmp / "ours_out")]
    md = f"{MAX_DIST:g}"
    N = {"ours": "ours: c2c_distances (exact)",
         "ours_max": f"ours: c2c_distances, max distance {md} m",
         "read": "ours: read the two PLY files (read_cloud), part of the command",
         "tree": f"ours: k-d trees over the {N_REF:,} reference points (spatially sorted, one per slab, built "
                 f"in parallel), part of c2c_distances",
         "cli": "ours: `mirrorlidar evaluate c2c` command (read PLY, write outputs)",
         "cli_max": f"ours: `mirrorlidar evaluate c2c --max-distance-m {md}` command",
         "o3d": "Open3D compute_point_cloud_distance (exact)",
         "scipy": "SciPy cKDTree, defaults (balanced build, 1 worker; exact)",
         "cc": "CloudCompare CLI -C2C_DIST, exact",
         "cc_max": f"CloudCompare CLI -C2C_DIST -MAX_DIST {md}"}
    out: dict[str, np.ndarray] = {}

    def o3d_run():
        a = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cmp_))
        b = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(ref))
        out["o3d"] = np.asarray(a.compute_point_cloud_distance(b))

    def scipy_run():
        out["scipy"] = cKDTree(ref).query(cmp_)[0]

    fns = {N["ours"]: lambda: out.__setitem__("ours", c2c_distances(cmp_, ref, keep_points=False).distances),
           N["ours_max"]: lambda: out.__setitem__("ours_max", c2c_distances(
               cmp_, ref, max_distance=MAX_DIST, keep_points=False).distances),
           N["read"]: lambda: (read_cloud(cmp_path), read_cloud(ref_path)),
           N["tree"]: lambda: ReferenceSlabs(ref, SLABS_PER_THREAD * local_workers()),  # as c2c_distances builds it
           N["cli"]: lambda: subprocess.run(cli, check=True, capture_output=True),
           N["cli_max"]: lambda: subprocess.run(cli + ["--max-distance-m", str(MAX_DIST)], check=True,
                                               capture_output=True),
           N["o3d"]: o3d_run,
           N["scipy"]: scipy_run}
    have_cc = bool(shutil.which("CloudCompare") and shutil.which("xvfb-run"))
    cc_comp: dict[str, list[float]] = {"cc": [], "cc_max": []}
    timed_out: set[str] = set()
    if have_cc:
        def cc_fn(key, max_dist):
            def run():
                w, c = cloudcompare(cmp_path, ref_path, tmp, max_dist, tag=key)
                if not np.isfinite(w):  # its time is a lower bound; no distances to compare
                    timed_out.add(key)
                    return
                cc_comp[key].append(c)
            return run

        fns[N["cc"]] = cc_fn("cc", None)
        fns[N["cc_max"]] = cc_fn("cc_max", MAX_DIST)
    for k in skip:
        fns.pop(N[k], None)
    slow = {}
    if have_cc and cc_exact_runs < runs and N["cc"] in fns:  # CC's exact run can take minutes: fewer of them
        slow = {N["cc"]: fns.pop(N["cc"])}
    loads: dict[str, list[float]] = {}

    def with_load(name, fn):  # the 1-min load average as each run starts, to print beside its time
        def run():
            loads.setdefault(name, []).append(os.getloadavg()[0])
            return fn()
        return run

    st = interleave({k: with_load(k, f) for k, f in fns.items()}, runs=runs, warmup=0)
    if slow:
        st.update(interleave({k: with_load(k, f) for k, f in slow.items()}, runs=cc_exact_runs, warmup=0))
    S = {k: st[v] for k, v in N.items() if v in st}
    for k in S:
        S[k]["load"] = loads.get(N[k], [float("nan")])

    # ----- table: each row against ours of the same kind (in process / command, exact / max distance)
    base_of = {"o3d": "ours", "scipy": "ours", "cc": "cli", "cc_max": "cli_max", "ours": "ours",
               "ours_max": "ours_max", "cli": "cli", "cli_max": "cli_max", "read": "cli", "tree": "ours"}
    lines = ["| method | wall time median (min–max), runs | CPU s (median) | load (1 min) at the runs | time / ours | "
             "note |", "|---|---|---|---|---|---|"]
    for key, r in S.items():
        note = ""
        if key in timed_out:
            note = f"**timed out after {CC_TIMEOUT:g} s** in at least one run: its time is a lower bound"
        elif key in cc_comp and cc_comp[key]:
            note = f"its own compute time {np.median(cc_comp[key]):.2f} s (median)"
        elif key in ("read", "tree"):
            note = "in process"
        b = S[base_of[key]]
        rel = "1.00× (ours)" if key == base_of[key] else f"{r['median'] / b['median']:.2f}×"
        if key in ("read", "tree"):
            rel = f"{r['median'] / b['median']:.0%} of our {'command' if key == 'read' else 'exact call'}"
        if key in ("cc", "cc_max"):  # round by round (same load) and by CPU seconds too
            rel += f"; CPU {r['cpu'] / b['cpu']:.2f}×"
            paired = _paired_ratio(r, b)
            if paired is not None:
                rel += f"; per round {paired:.2f}× (median)"
        load = ", ".join(f"{x:.1f}" for x in r["load"])
        lines.append(f"| {N[key]} | {fmt_time(r)}, {r['runs']} | {r['cpu']:.2f} | {load} | {rel} | {note} |")
    lines.append("")
    lines.append(f"{title}. " + "'time / ours' divides by ours of the same kind: in-process peers by our exact in-process "
                 "call, CloudCompare by our command with the same max distance; > 1 means ours is faster. "
                 "CPU s include child processes (the commands, CloudCompare and its X server).")
    targets = []
    o3d_ratio = S["o3d"]["median"] / S["ours"]["median"] if "o3d" in S and "ours" in S else None
    diffs = [f"max |ours − {name}| = {np.abs(out['ours'] - out[k]).max():.1e} m"
             for k, name in (("o3d", "Open3D"), ("scipy", "SciPy")) if k in out]
    agr = []
    if have_cc:
        agr = ["| max distance | mean ours | mean CloudCompare | std ours | std CloudCompare | max abs diff |",
               "|---|---|---|---|---|---|"]
        worst = 0.0
        for key, mdist in (("cc", None), ("cc_max", MAX_DIST)):
            if key not in S or key in timed_out:
                continue
            cc = read_cloud(tmp / f"{key}_cmp.ply")
            fkey = next(k for k in cc.fields if "C2C" in k or "dist" in k.lower())
            ccd = np.asarray(cc.fields[fkey], dtype=float)
            res = c2c_distances(cmp_, ref, max_distance=mdist, keep_points=False)
            m1, s1 = res.statistics["mean"], res.statistics["std"]
            worst = max(worst, abs(m1 - ccd.mean()), abs(s1 - ccd.std()))
            agr.append(f"| {mdist if mdist else '—'} | {m1:.7f} | {ccd.mean():.7f} | {s1:.7f} | {ccd.std():.7f} | "
                       f"{float(np.abs(res.distances - ccd).max()):.2e} |")
        targets.append((7, "C2C mean and std equal CloudCompare's to 1e-5 m",
                        f"largest difference {worst:.1e} m", worst <= 1e-5))
        for key, label in (("cc", "exact"), ("cc_max", f"with max distance {md} m")):
            if key not in S:
                targets.append((20, f"≥ 3× faster than the CloudCompare CLI, {label}", "not run this time "
                                "(--skip)", None))
                continue
            ratio = S[key]["median"] / S[base_of[key]]["median"]
            targets.append((7, f"≥ 3× faster than the CloudCompare CLI, {label} (our command vs its command)",
                            f"{ratio:.2f}× (ours {S[base_of[key]]['median']:.2f} s, CloudCompare "
                            f"{S[key]['median']:.2f} s)", ratio >= 3.0))
    else:
        targets.append((7, "≥ 3× faster than the CloudCompare CLI", "CloudCompare not installed here: "
                        "not measured", False))
    if o3d_ratio is not None:
        targets.append((7, "no slower than Open3D compute_point_cloud_distance (in process, exact)",
                        f"Open3D takes {o3d_ratio:.2f}× our time", o3d_ratio >= 1.0))
    behind = []
    if have_cc:
        for key, cli_key, ip_key, label in (("cc", "cli", "ours", "exact"),
                                            ("cc_max", "cli_max", "ours_max", f"with --max-distance-m {md}")):
            if key not in S:
                continue
            ratio = S[key]["median"] / S[cli_key]["median"]
            if ratio >= 3.0:
                continue
            cmd, rd, dist = S[cli_key]["median"], S["read"]["median"], S[ip_key]["median"]
            rest = max(cmd - rd - dist, 0.0)
            tr = S["tree"]["median"]
            parts = sorted([(rd, "reading the two PLY files"), (tr, "the KD-tree build over the reference"),
                            (max(dist - tr, 0.0), "the nearest-neighbour queries"),
                            (rest, "the rest (interpreter start-up, imports, writing json/parquet/figures)")],
                           reverse=True)
            speed = (f"our command is {ratio:.2f}× faster than CloudCompare's" if ratio >= 1 else
                     f"CloudCompare's command is {1 / ratio:.2f}× faster than ours")
            behind.append(
                f"c2c {label}: {speed} (target 3×). Of our command's {cmd:.2f} s, "
                + ", ".join(f"{name} {t:.2f} s" for t, name in parts)
                + f"; CloudCompare computes for {np.median(cc_comp[key]):.2f} s of its {S[key]['median']:.2f} s. "
                f"The largest share of ours is {parts[0][1].split(' (')[0]}, so that is what bounds the ratio."
                + ("" if key == "cc" or "cc" not in S else
                   f" The max-distance option speeds our distances up {S['ours']['median'] / dist:.2f}× over "
                   f"the exact ones, CloudCompare's {S['cc']['median'] / S['cc_max']['median']:.2f}×; the "
                   f"KD-tree build ({tr:.2f} s) is paid in full either way."))
    if o3d_ratio is not None and o3d_ratio < 1.0:
        behind.append(f"c2c exact, in process: Open3D is {1 / o3d_ratio:.2f}× faster than ours.")
    body = (f"### Pair: {title}\n\nReference {N_REF:,} points, compared {N_CMP:,} points with {OUTLIER_SHARE:.0%} "
            f"outliers. {runs} rounds, every method once per round"
            + (f" (CloudCompare exact: {cc_exact_runs} runs after them)" if slow else "") + ".\n\n"
            + "\n".join(lines) + "\n\nAgreement of the exact in-process peers with ours: " + "; ".join(diffs)
            + ".\n\n" + ("Agreement with CloudCompare (its distances are float32):\n\n" + "\n".join(agr) + "\n\n"
                         if agr else "CloudCompare is not installed here: its rows are not measured.\n\n")
            )
    targets = [(t[0], f"{pair}: {t[1]}", t[2], t[3]) for t in targets]
    behind = [f"{pair}: {b}" for b in behind]
    return body, targets, behind


def _paired_ratio(peer: dict, ours: dict) -> float | None:
    """Median over rounds of peer wall / our wall, each pair run one after the other (same load);
    None when the two were not run in the same rounds."""
    if peer["runs"] != ours["runs"] or peer is ours:
        return None
    return float(np.median(np.asarray(peer["walls"]) / np.asarray(ours["walls"])))


def main() -> None:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", default="room,surface", help="comma-separated: room, surface")
    ap.add_argument("--runs", type=int, default=RUNS)
    ap.add_argument("--cc-exact-runs", type=int, default=None, help="CloudCompare exact runs [default --runs]")
    ap.add_argument("--skip", default="", help="comma-separated rows to leave out to save time: KEY (every pair) "
                                               "or PAIR:KEY, e.g. scipy,surface:cc")
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench_c2c_"))
    bodies, targets, behind = [], [], []
    try:
        for key in a.pairs.split(","):
            items = [x.strip() for x in a.skip.split(",") if x.strip()]
            skip = {x.split(":", 1)[-1] for x in items if ":" not in x or x.split(":", 1)[0] == key.strip()}
            b, t, bh = run_pair(key.strip(), tmp, a.runs, a.cc_exact_runs or a.runs, skip)
            bodies.append(b)
            targets += t
            behind += bh
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    have_cc = bool(shutil.which("CloudCompare") and shutil.which("xvfb-run"))
    cc_version = "CloudCompare (Debian package) " + _cc_version() if have_cc else "CloudCompare absent"
    body = "\n".join(bodies) + "\n" + targets_table(targets) + "\n\n" + behind_section(behind) + f"\n\n{cc_version}.\n"
    path = write_results("c2c", "Cloud-to-cloud distances (C2C), 1 M vs 5 M points", body)
    print(path.read_text())


def _cc_version() -> str:
    try:
        v = subprocess.run(["dpkg-query", "-W", "-f", "${Version}", "cloudcompare"], capture_output=True,
                           text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        v = ""
    return v or "(version unknown)"


if __name__ == "__main__":
    main()
