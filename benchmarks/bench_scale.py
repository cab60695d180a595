"""Tiled, out-of-core C2C and DEM differences at growing size (issue 20, item 5).

Data: a rolling terrain surface (``z = 0.5 sin(x/7) + 0.3 cos(y/5)``) sampled at 400 reference
points/m² and 100 compared points/m² (2 cm noise, 2 % outliers 5–50 m off the surface), the
area growing with N, so density and tile size stay fixed and only the amount grows. Both
clouds are LAZ files written chunk by chunk into a temporary folder (never whole in memory),
and a 1 m GeoTIFF DEM of the same terrain. Each case runs in a fresh child process (so its peak
RSS is its own): ``c2c_distances_tiled`` exact and with max distance 1 m, and
``dem_differences_tiled``, reading the LAZ files through an on-disk tile index (built in the
first, "cold", run and reused by the others), on the local scheduler and on a
``distributed.LocalCluster`` of 2 single-threaded workers. On the smallest case the tiled
result is compared with the in-memory ``c2c_distances`` / ``dem_differences`` on the same files.

Usage: ``python benchmarks/bench_scale.py [N_MILLIONS ...] [--append]`` (default 1 10). 50 (the
issue's Done-when size, 50 M vs 200 M) runs only the cold exact C2C on the local scheduler, it
takes long on this shared 2-core machine; ``--append`` adds its table to the existing results.

``python benchmarks/bench_scale.py --cli [--max-distance M] [--tile-m T] N_MILLIONS ...`` times the whole
``mirrorlidar evaluate c2c`` command instead (start-up, both tile indexes built cold, the tiled
evaluation, writing distances.parquet) under ``/usr/bin/time -v`` for each size in turn: wall,
peak RSS of the command, CPU seconds, the index build time of each file (from the toolkit's log),
load before and after; each size's files are generated into a fresh temporary folder
(``$BENCH_SCALE_TMP`` or the system's) and deleted after it, and a table is appended to
results/scale.md.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from benchmarks._common import RESULTS_DIR, write_results  # noqa: E402

CMP_DENSITY = 100.0  # compared points per m²
REF_FACTOR = 4
OUTLIER_SHARE = 0.02
CHUNK = 2_000_000
PY = str(ROOT / ".venv" / "bin" / "python")
BIG_MILLIONS = 50.0


def terrain(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return 0.5 * np.sin(x / 7.0) + 0.3 * np.cos(y / 5.0)


def write_laz(path: Path, n: int, side: float, seed: int, noise: float, outliers: float) -> None:
    """n points over [0, side]² in chunks through laspy's writer (bounded memory): one pass,
    each chunk drawn once and compressed by lazrs on all cores where available."""
    import laspy

    header = laspy.LasHeader(point_format=6, version="1.4")
    header.offsets = np.array([0.0, 0.0, -60.0])
    header.scales = np.array([1e-4, 1e-4, 1e-4])
    rng = np.random.default_rng(seed)
    backend = laspy.LazBackend.LazrsParallel if laspy.LazBackend.LazrsParallel.is_available() else None
    with laspy.open(path, mode="w", header=header, laz_backend=backend) as w:
        for s in range(0, n, CHUNK):
            m = min(CHUNK, n - s)
            xy = rng.uniform(0, side, (m, 2))
            z = terrain(xy[:, 0], xy[:, 1]) + rng.normal(0, noise, m)
            k = int(outliers * m)
            if k:
                i = rng.choice(m, k, replace=False)
                z[i] += rng.uniform(5, 50, k) * rng.choice([-1, 1], k)
            rec = laspy.ScaleAwarePointRecord.zeros(m, header=header)
            rec.x, rec.y, rec.z = xy[:, 0], xy[:, 1], z
            w.write_points(rec)


def write_dem_tif(path: Path, side: float) -> None:
    from affine import Affine
    from pyproj import CRS

    from toolkit.io.dem import DEM, write_dem

    n = int(math.ceil(side)) + 2
    t = Affine(1.0, 0, -1.0, 0, -1.0, n - 1.0)
    dem = DEM(z=np.zeros((n, n)), transform=t, crs=CRS.from_epsg(32633))
    x, y = dem.cell_centers()
    dem.z = terrain(x, y)
    write_dem(path, dem, dtype="float64")


CHILD = r"""
import json, os, resource, sys, time
import numpy as np
args = json.loads(sys.argv[1])
from toolkit.evaluation.tiles import c2c_distances_tiled, dem_differences_tiled
t0 = time.perf_counter()
cluster = None
sched = None
if args["cluster"]:
    import distributed
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                       dashboard_address=None, silence_logs=40)
    sched = cluster.scheduler_address
t1 = time.perf_counter()
if args["kind"] == "dem":
    res = dem_differences_tiled(args["cmp"], args["dem"], cloud_crs="EPSG:32633", tile_m=args["tile_m"],
                                scheduler=sched, index_dir=args["idx"] + "/dem", in_memory_points=0)
    values = res.dz
else:
    res = c2c_distances_tiled(args["cmp"], args["ref"], max_distance=args["max_distance"], tile_m=args["tile_m"],
                              scheduler=sched, index_dir=args["idx"], in_memory_points=0)
    values = res.distances
wall = time.perf_counter() - t1
if args.get("save"):
    np.save(args["save"], values)
if cluster is not None:
    cluster.close()
ru = resource.getrusage(resource.RUSAGE_SELF)
ch = resource.getrusage(resource.RUSAGE_CHILDREN)
print(json.dumps({"wall": wall, "startup": t1 - t0, "rss_gib": ru.ru_maxrss / 2**20,
                  "child_rss_gib": ch.ru_maxrss / 2**20, "n": int(values.size),
                  "count": int(res.statistics["count"]), "mean": res.statistics["mean"]}))
"""

REFERENCE_CHILD = r"""
import json, sys, time, resource
import numpy as np
args = json.loads(sys.argv[1])
from toolkit.io.clouds import read_cloud
t = time.perf_counter()
C = read_cloud(args["cmp"]).xyz
if args["kind"] == "dem":
    from toolkit.evaluation.dem import dem_differences
    from toolkit.io.dem import read_dem
    v = dem_differences(C, read_dem(args["dem"]), cloud_crs="EPSG:32633").dz
else:
    from toolkit.evaluation.c2c import c2c_distances
    v = c2c_distances(C, read_cloud(args["ref"]).xyz, max_distance=args["max_distance"], keep_points=False).distances
np.save(args["save"], v)
print(json.dumps({"wall": time.perf_counter() - t, "rss_gib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20}))
"""


def generate(case: Path, n: int, dem: bool = True) -> tuple[float, float]:
    """The benchmark's files for n compared points in `case`: ref.laz (REF_FACTOR x n), cmp.laz
    and (if `dem`) dem.tif; returns (seconds, GiB of LAZ)."""
    side = math.sqrt(n / CMP_DENSITY)
    t = time.perf_counter()
    write_laz(case / "ref.laz", REF_FACTOR * n, side, seed=1, noise=0.01, outliers=0.0)
    write_laz(case / "cmp.laz", n, side, seed=2, noise=0.02, outliers=OUTLIER_SHARE)
    if dem:
        write_dem_tif(case / "dem.tif", side)
    return time.perf_counter() - t, sum(p.stat().st_size for p in case.glob("*.laz")) / 2**30


def _uptime() -> str:
    return "{:.2f}/{:.2f}/{:.2f}".format(*os.getloadavg())


def _time_v(text: str) -> dict[str, float]:
    """Wall, user, system seconds and peak RSS (GiB) from ``/usr/bin/time -v``'s report."""
    out: dict[str, float] = {}
    for line in text.splitlines():
        key, _, val = line.strip().rpartition(": ")
        if key.startswith("Elapsed (wall clock)"):
            parts = [float(x) for x in val.split(":")]
            out["wall"] = sum(v * 60 ** i for i, v in enumerate(reversed(parts)))
        elif key == "User time (seconds)":
            out["user"] = float(val)
        elif key == "System time (seconds)":
            out["sys"] = float(val)
        elif key == "Maximum resident set size (kbytes)":
            out["rss_gib"] = float(val) / 2**20
    return out


def cli_case(nm: float, max_distance: float | None, tile_m: float | None) -> dict:
    """Generate one size, run ``mirrorlidar evaluate c2c`` on it cold, measure, delete the files."""
    import re

    n = int(nm * 1e6)
    tmp = Path(tempfile.mkdtemp(prefix=f"bench_scale_cli_{nm:g}M_", dir=os.environ.get("BENCH_SCALE_TMP")))
    log_path = Path(tempfile.gettempdir()) / f"bench_scale_cli_{nm:g}M.log"
    r: dict = {"nm": nm, "n": n, "load_gen": _uptime()}
    try:
        r["gen"], r["laz_gib"] = generate(tmp, n, dem=False)
        cmd = ["/usr/bin/time", "-v", str(ROOT / ".venv" / "bin" / "mirrorlidar"), "-v", "evaluate", "c2c",
               str(tmp / "cmp.laz"), str(tmp / "ref.laz"), "-o", str(tmp / "out")]
        if max_distance is not None:
            cmd += ["--max-distance-m", f"{max_distance:g}"]
        if tile_m is not None:
            cmd += ["--tile-m", f"{tile_m:g}"]
        env = dict(os.environ, MIRRORLIDAR_TILE_CACHE=str(tmp / "tiles"))
        r["load0"] = _uptime()
        with open(log_path, "w", encoding="utf-8") as logf:
            proc = subprocess.run(cmd, cwd=ROOT, env=env, stdout=logf, stderr=subprocess.STDOUT, text=True)
        r["load1"] = _uptime()
        text = log_path.read_text(encoding="utf-8")
        if proc.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}); see {log_path}")
        r.update(_time_v(text))
        r["index"] = {Path(m.group(1)).name: (int(m.group(2)), float(m.group(3))) for m in
                      re.finditer(r"INFO \S+: (\S+): indexed (\d+) points .* in (\S+) s$", text, re.M)}
        r["index_gib"] = sum(f.stat().st_size for f in (tmp / "tiles").rglob("*") if f.is_file()) / 2**30
        stats = json.loads((tmp / "out" / "c2c.json").read_text(encoding="utf-8"))
        r["stats"] = stats.get("statistics", stats)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return r


def main_cli(argv: list[str]) -> None:
    opts: dict[str, float | None] = {"--max-distance": None, "--tile-m": None}
    for o in opts:
        if o in argv:
            i = argv.index(o)
            opts[o] = float(argv[i + 1])
            argv = argv[:i] + argv[i + 2:]
    md, tile_m = opts["--max-distance"], opts["--tile-m"]
    sizes = [float(a) for a in argv if a != "--cli"]
    mode = "exact" if md is None else f"max distance {md:g} m"
    lines = ["| compared | reference | mode | generation s (LAZ GiB) | index build s (cmp / ref) | index GiB "
             "| command wall s | user + sys s | peak RSS GiB | compared points/s | load before -> after |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    done = []
    for nm in sizes:
        r = cli_case(nm, md, tile_m)
        done.append(r)
        ic, ir = (f"{r['index'][f][1]:.0f}" if f in r["index"] else "in memory" for f in ("cmp.laz", "ref.laz"))
        lines.append(f"| {nm:g} M | {REF_FACTOR * nm:g} M | {mode} | {r['gen']:.0f} ({r['laz_gib']:.2f}) | "
                     f"{ic} / {ir} | {r['index_gib']:.2f} | {r['wall']:.0f} | "
                     f"{r['user'] + r['sys']:.0f} | {r['rss_gib']:.2f} | {r['n'] / r['wall'] / 1e6:.3f} M | "
                     f"{r['load0']} -> {r['load1']} |")
        print(lines[-1], json.dumps({k: r[k] for k in ("stats",)}, default=str)[:400], flush=True)
    growth = []
    base = min(done, key=lambda x: x["nm"])
    for r in sorted(done, key=lambda x: x["nm"]):
        if r is base:
            continue
        f = r["nm"] / base["nm"]
        nlogn = f * math.log(r["n"]) / math.log(base["n"])
        growth.append(f"- {base['nm']:g} M -> {r['nm']:g} M ({f:g}x points): command wall {r['wall'] / base['wall']:.1f}x "
                      f"(N^{math.log(r['wall'] / base['wall']) / math.log(f):.2f}), CPU "
                      f"{(r['user'] + r['sys']) / (base['user'] + base['sys']):.1f}x "
                      f"(N^{math.log((r['user'] + r['sys']) / (base['user'] + base['sys'])) / math.log(f):.2f}); "
                      f"N log N would be {nlogn:.1f}x")
    stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    body = (f"\n### Whole command, `mirrorlidar evaluate c2c` ({mode}), cold (measured {stamp})\n\n"
            f"`python benchmarks/bench_scale.py --cli"
            f"{'' if md is None else f' --max-distance {md:g}'}{'' if tile_m is None else f' --tile-m {tile_m:g}'} "
            f"{' '.join(f'{x:g}' for x in sizes)}`: "
            f"each size generated into a temporary folder, the command run once under `/usr/bin/time -v` "
            f"(peak RSS = the command's maximum resident set), a file of over 30 M points "
            f"indexed on disk in the run (`$MIRRORLIDAR_TILE_CACHE` in the folder; a smaller one is indexed in "
            f"memory, so it has no build time here), files deleted after. Load is the "
            f"1/5/15 min average on 2 cores shared with other engineers' jobs.\n\n" + "\n".join(lines)
            + ("\n\nGrowth with N (whole command, index builds included):\n\n" + "\n".join(growth) if growth else "")
            + "\n")
    with open(RESULTS_DIR / "scale.md", "a", encoding="utf-8") as f:
        f.write(body)
    print(body)


def child(code: str, args: dict) -> dict:
    out = subprocess.run([PY, "-c", code, json.dumps(args)], cwd=ROOT, check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    if "--cli" in sys.argv[1:]:
        main_cli(sys.argv[1:])
        return
    append = "--append" in sys.argv[1:]
    sizes = [float(a) for a in sys.argv[1:] if a != "--append"] or [1.0, 10.0]
    tmp = Path(tempfile.mkdtemp(prefix="bench_scale_"))
    rows, checks, growth = [], [], []
    load0 = os.getloadavg()
    try:
        for nm in sizes:
            n = int(nm * 1e6)
            case = tmp / f"n{nm:g}M"
            case.mkdir()
            gen, sz = generate(case, n)
            base = {"cmp": str(case / "cmp.laz"), "ref": str(case / "ref.laz"), "dem": str(case / "dem.tif"),
                    "idx": str(case / "tiles"), "tile_m": 50.0}
            big = nm >= BIG_MILLIONS  # the Done-when size: one cold exact C2C run, local scheduler
            for kind, md in ((("c2c", None),) if big else (("c2c", None), ("c2c", 1.0), ("dem", None))):
                for cluster in ((False,) if big else (False, True)):
                    for run in (("cold",) if big else ("cold", "warm") if not cluster else ("warm",)):
                        a = dict(base, kind=kind, max_distance=md, cluster=cluster)
                        small = nm == min(sizes) and not cluster and run == "warm"
                        if small:
                            a["save"] = str(case / f"tiled_{kind}_{md}.npy")
                        if run == "cold":
                            shutil.rmtree(case / "tiles", ignore_errors=True)
                        r = child(CHILD, a)
                        label = f"{kind}" + (" exact" if kind == "c2c" and md is None else "") + \
                                (f" max {md:g} m" if md else "")
                        sched = "LocalCluster(2 workers)" if cluster else "local threads"
                        rss = max(r["rss_gib"], r["child_rss_gib"]) if cluster else r["rss_gib"]
                        rows.append((nm, label, sched, run, r["wall"], rss, n / r["wall"], r["count"]))
                        if run == "warm" and not cluster:
                            growth.append((label, nm, r["wall"]))
                        if small:
                            ref_r = child(REFERENCE_CHILD, dict(a, save=str(case / f"mem_{kind}_{md}.npy")))
                            x = np.load(case / f"tiled_{kind}_{md}.npy")
                            y = np.load(case / f"mem_{kind}_{md}.npy")
                            same = bool(np.array_equal(x, y, equal_nan=True))
                            checks.append(f"{nm:g} M {label}: tiled (LAZ via disk index) vs in-memory "
                                          f"{'identical' if same else 'DIFFERENT'} for all {x.size:,} points "
                                          f"(in-memory path {ref_r['wall']:.1f} s, {ref_r['rss_gib']:.2f} GiB peak RSS)")
            rows.append((nm, f"(generation of the LAZ files, {sz:.2f} GiB)", "—", "—", gen, float("nan"), float("nan"), n))
            shutil.rmtree(case, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    load1 = os.getloadavg()
    lines = ["| compared points | evaluation | scheduler | run | wall s | peak RSS GiB | compared points/s | compared |",
             "|---|---|---|---|---|---|---|---|"]
    for nm, label, sched, run, wall, rss, pps, cnt in rows:
        lines.append(f"| {nm:g} M | {label} | {sched} | {run} | {wall:.1f} | "
                     f"{'' if not np.isfinite(rss) else f'{rss:.2f}'} | "
                     f"{'' if not np.isfinite(pps) else f'{pps / 1e6:.2f} M'} | {cnt:,} |")
    gl = []
    for label in sorted({g[0] for g in growth}):
        pts = sorted((nm, w) for lab, nm, w in growth if lab == label)
        if len(pts) >= 2:
            (n0, w0), (n1, w1) = pts[0], pts[-1]
            expo = math.log(w1 / w0) / math.log(n1 / n0)
            nlogn = (n1 * math.log(n1 * 1e6)) / (n0 * math.log(n0 * 1e6))
            gl.append(f"- {label}: {w0:.1f} s at {n0:g} M -> {w1:.1f} s at {n1:g} M: time grows as N^{expo:.2f} "
                      f"(N log N would be {nlogn:.1f}x, measured {w1 / w0:.1f}x)")
    body = (f"Reference = {REF_FACTOR}x compared points; {CMP_DENSITY:g} compared points/m², 2 % outliers 5–50 m off "
            f"the surface; 50 m tiles; LAZ on disk; tile index in the run's folder (cold = index built in the run, "
            f"warm = reused). Peak RSS is the child process's (for the cluster the larger of the client and its "
            f"workers). Load average at start {load0[0]:.2f}/{load0[1]:.2f}/{load0[2]:.2f}, at end "
            f"{load1[0]:.2f}/{load1[1]:.2f}/{load1[2]:.2f} on 2 cores shared with six other engineers' jobs: wall "
            f"times are inflated and noisy; one run per row.\n\n" + "\n".join(lines)
            + "\n\n### Growth with N\n\n" + ("\n".join(gl) or "- one size only") + "\n\n### Equality with the in-memory path\n\n"
            + "\n".join(f"- {c}" for c in checks) + "\n")
    if append:  # a further size measured in a separate run, added below the earlier ones
        path = RESULTS_DIR / "scale.md"
        stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
        with open(path, "a", encoding="utf-8") as f:
            f.write(f"\n### Added run, {', '.join(f'{x:g} M' for x in sizes)} (measured {stamp})\n\n{body.strip()}\n")
    else:
        path = write_results("scale", "Tiled out-of-core C2C and DEM differences", body,
                             extra_versions=("dask", "distributed", "laspy"))
    print(path.read_text())


if __name__ == "__main__":
    main()
