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
    """n points over [0, side]² in chunks through laspy's writer (bounded memory)."""
    import laspy

    header = laspy.LasHeader(point_format=6, version="1.4")
    header.offsets = np.array([0.0, 0.0, -60.0])
    header.scales = np.array([1e-4, 1e-4, 1e-4])
    rng = np.random.default_rng(seed)
    with laspy.open(path, mode="w", header=header) as w:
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


def child(code: str, args: dict) -> dict:
    out = subprocess.run([PY, "-c", code, json.dumps(args)], cwd=ROOT, check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    append = "--append" in sys.argv[1:]
    sizes = [float(a) for a in sys.argv[1:] if a != "--append"] or [1.0, 10.0]
    tmp = Path(tempfile.mkdtemp(prefix="bench_scale_"))
    rows, checks, growth = [], [], []
    load0 = os.getloadavg()
    try:
        for nm in sizes:
            n = int(nm * 1e6)
            side = math.sqrt(n / CMP_DENSITY)
            case = tmp / f"n{nm:g}M"
            case.mkdir()
            t = time.perf_counter()
            write_laz(case / "ref.laz", REF_FACTOR * n, side, seed=1, noise=0.01, outliers=0.0)
            write_laz(case / "cmp.laz", n, side, seed=2, noise=0.02, outliers=OUTLIER_SHARE)
            write_dem_tif(case / "dem.tif", side)
            gen = time.perf_counter() - t
            sz = sum(p.stat().st_size for p in case.glob("*.laz")) / 2**30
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
