"""Mapping benchmark (issue 6): the full simulated NPP loop through `mirrorlidar map`.

Generates (or reuses) the `simulate mapping` dataset of the whole ≥ 200 m loop with the VLP-16,
then maps it three ways — EKF odometry + NDT factor graph (the paper's §5 pipeline), KISS-ICP
lidar-only odometry + the same graph, and the VLP-16 stream with the EKF — and grades each
against the truth: evo APE RMSE (SE(3) alignment), map-to-truth-surface distances, speed
against real time (wall clock, median of `--runs` runs for the main mode).

    python benchmarks/bench_mapping.py [--data DIR] [--runs 5] [--regen]
    python benchmarks/bench_mapping.py --rss 150,600,3600 [--rss-dir /tmp/...] [--keep]

`--rss`: peak RSS and wall time of `mirrorlidar map` (its own process, EKF trajectory source, the
config `simulate mapping` writes) against the run's length (issue 16). Each run is simulated into
`--rss-dir` unless already there (runs longer than the scene's ~600 s loop drive it several
times), mapped, and deleted afterwards unless `--keep`; the section "Peak RSS against run length"
of benchmarks/results/mapping.md is replaced.

A reused dataset keeps its data files; the configs are written again by the current
`simulate mapping` code (`*_bench.yaml` beside the dataset's own), so the options measured
are the ones `simulate mapping` would write today.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import resource
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._common import machine, status, write_results  # noqa: E402
from toolkit.evaluation.trajectory import ape_rmse_interpolated  # noqa: E402

SHORT_LOOP = ((10.0, 10.0), (20.0, 10.0), (20.0, 14.5), (10.0, 14.5), (10.0, 10.0))


def _load_traj(path):
    from toolkit.io.trajectory import read_tum
    from toolkit.unwarp import Trajectory

    t = read_tum(path)
    return Trajectory(t.t, t.poses)


def _grade(data: Path, out: Path, scene) -> dict:
    import open3d as o3d

    from toolkit.io.clouds import read_cloud

    truth = _load_traj(data / "truth_tum.txt")
    est = _load_traj(out / "trajectory_tum.txt")
    cloud = read_cloud(out / "map.ply")
    d = scene.raycaster.compute_distance(o3d.core.Tensor(cloud.xyz.astype(np.float32))).numpy()
    g = json.loads((out / "graph.json").read_text())
    rej = g["ndt"]["rejected"]
    return {"ape_m": ape_rmse_interpolated(est, truth), "map_median_m": float(np.median(d)), "map_p90_m": float(np.percentile(d, 90)),
            "map_points": int(len(d)), "nodes": len(g["nodes"]), "ndt_accepted": len(g["ndt"]["accepted"]),
            "ndt_rejected": len(rej), "loops": g["factors"]["ndt_loop"], "seconds": g["seconds"]}


def _configs(data: Path, vlp16: bool) -> tuple[Path, Path | None]:
    """Write today's `simulate mapping` configs beside a (possibly reused) dataset."""
    from toolkit.sim.mapping_dataset import MappingDatasetConfig, _map_yaml

    main = data / "map_bench.yaml"
    main.write_text(_map_yaml(MappingDatasetConfig(), vlp16=False))
    other = None
    if vlp16:
        other = data / "map_vlp16_bench.yaml"
        other.write_text(_map_yaml(MappingDatasetConfig(), vlp16=True))
    return main, other


def _load() -> str:
    return "/".join(f"{v:.1f}" for v in os.getloadavg())


def _run(cfg_path: Path, out: Path) -> float:
    from toolkit.stages.map import load_config, map_from_config

    cfg = load_config(cfg_path)
    t0 = time.perf_counter()
    map_from_config(cfg, out)
    return time.perf_counter() - t0


RSS_SECTION = "### Peak RSS against run length"


def _cli() -> str:
    return str(Path(sys.executable).with_name("mirrorlidar"))


def _simulate(seconds: float, out: Path) -> float:
    """`mirrorlidar simulate mapping --seconds S` into `out` (several laps of the scene's loop when
    S is longer than one); returns its wall time."""
    import subprocess

    from toolkit.sim.scenes import build_scene

    loop = [tuple(map(float, p[:2])) for p in np.asarray(build_scene("npp", seed=0).path)]
    if loop[0] == loop[-1]:
        loop = loop[:-1]
    laps = int(np.ceil(seconds / 590.0))
    wp = ";".join(f"{x:.6f},{y:.6f}" for x, y in loop * laps + loop[:1])
    t0 = time.perf_counter()
    subprocess.run([_cli(), "simulate", "mapping", "--seconds", str(seconds), "--waypoints", wp, "-o", str(out)],
                   check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


#: Starts the command in argv[2:] and writes its ru_maxrss (KiB) to argv[1]. Linux carries a
#: process's peak RSS across fork and exec (the forked copy of the parent's memory counts), so a
#: command spawned by this benchmark's own process, which holds the previous run's graded map
#: (GBs), reported that as its peak: 2356 MiB for the 3600 s run whose sampled peak was 703 MiB,
#: and 1602 MiB for a 150 s run (712 MiB sampled) spawned by a process holding 1.5 GiB. Spawned
#: from this small launcher instead, the figure is the command's own.
LAUNCHER = ("import os, subprocess, sys; p = subprocess.Popen(sys.argv[2:]); _, st, ru = os.wait4(p.pid, 0); "
            "open(sys.argv[1], 'w').write(str(ru.ru_maxrss)); sys.exit(os.waitstatus_to_exitcode(st))")


def rss_run(cfg: Path, out: Path, sample_s: float = 0.2) -> dict:
    """`mirrorlidar map CFG -o OUT` in its own process, spawned by a small launcher (`LAUNCHER`):
    peak RSS (the kernel's ru_maxrss of the command, as /usr/bin/time -v reports it), wall and
    CPU time, and the RSS (psutil, sampled every `sample_s`) reached by the end of each phase
    line the command prints (stderr not a terminal)."""
    import subprocess
    import sys
    import tempfile
    import threading

    import psutil

    load = _load()
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        maxrss = Path(tmp) / "maxrss"
        proc = subprocess.Popen([sys.executable, "-c", LAUNCHER, str(maxrss), _cli(), "map", str(cfg), "-o", str(out)],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        launcher = psutil.Process(proc.pid)
        high = [0]
        done = threading.Event()

        def sample() -> None:
            while not done.is_set():
                try:
                    high[0] = max([high[0]] + [c.memory_info().rss for c in launcher.children()])
                except psutil.Error:
                    pass
                done.wait(sample_s)

        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
        phases = []
        for line in proc.stderr:  # type: ignore[union-attr]
            if line.startswith("map: "):
                phases.append((line[5:].split(":")[0], round(time.perf_counter() - t0, 1), high[0] / 2**20))
        _, status, usage = os.wait4(proc.pid, 0)  # CPU: the launcher's and the command's it waited for
        proc.returncode = os.waitstatus_to_exitcode(status)
        done.set()
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            raise RuntimeError(f"mirrorlidar map {cfg} failed ({proc.returncode})")
        peak_kib = int(maxrss.read_text())
    stats = json.loads((out / "stage.json").read_text())["statistics"]
    return {"peak_mib": peak_kib / 1024, "sampled_mib": high[0] / 2**20, "wall_s": wall,
            "cpu_s": usage.ru_utime + usage.ru_stime, "load_before": load, "load_after": _load(),
            "phases": phases, "stats": stats}


#: Map points graded against the scene per run of the RSS section (a random subset of the map).
GRADE_POINTS = 3_000_000


def _grade_streamed(data: Path, out: Path) -> dict:
    """APE of a run's trajectory (SE(3)-aligned) and the distance of up to GRADE_POINTS random
    map points to the scene's true surfaces: that memory stays flat does not cost accuracy."""
    import open3d as o3d

    from toolkit.io.clouds import read_cloud
    from toolkit.sim.scenes import build_scene

    truth = _load_traj(data / "truth_tum.txt")
    ape = ape_rmse_interpolated(_load_traj(out / "trajectory_tum.txt"), truth)
    xyz = read_cloud(out / "map.ply").xyz
    pick = np.random.default_rng(0).choice(len(xyz), min(len(xyz), GRADE_POINTS), replace=False)
    scene = build_scene("npp", seed=0)
    d = scene.raycaster.compute_distance(o3d.core.Tensor(xyz[pick].astype(np.float32))).numpy()
    return {"ape_m": ape, "alignment": truth_alignment(truth), "map_median_m": float(np.median(d)),
            "map_p90_m": float(np.percentile(d, 90)), "graded_points": int(len(pick))}


def truth_alignment(truth) -> str:
    """``se3``, or ``origin`` when the truth's positions have no spread for Umeyama's alignment
    (a straight leg: `ape_rmse_interpolated` then aligns by the first pose), by evo's own test."""
    from evo.core.geometry import GeometryException, umeyama_alignment

    P = truth.interpolate(truth.t)[:, :3, 3].T
    try:
        umeyama_alignment(P, P)
    except GeometryException:
        return "origin"
    return "se3"


def rss_benchmark(lengths: list[float], folder: Path, keep: bool, reuse: bool = False) -> str:
    """The RSS section: one `rss_run` per run length (data simulated when absent). Each run's
    figures go to ``rss_<S>.json`` in `folder`; with `reuse` a run found there is not made again
    (the runs of one section can then be made at different times, each with its own load)."""
    import shutil

    rows, profiles, peaks, graded = [], [], [], []
    for seconds in lengths:
        data = folder / f"sim_{seconds:g}"
        saved = folder / f"rss_{seconds:g}.json"
        if reuse and saved.is_file():
            r = json.loads(saved.read_text())
        else:
            made = not (data / "manifest.json").is_file()
            gen = _simulate(seconds, data) if made else 0.0
            out = folder / f"out_{seconds:g}"
            shutil.rmtree(out, ignore_errors=True)
            r = rss_run(data / "map.yaml", out)
            r["simulation_s"], r["measured_utc"] = gen, time.strftime("%H:%M UTC", time.gmtime())
            r["grade"] = _grade_streamed(data, out)
            saved.write_text(json.dumps(r))
            shutil.rmtree(out, ignore_errors=True)
            if made and not keep:
                shutil.rmtree(data, ignore_errors=True)
        gen = r["simulation_s"]
        st = r["stats"]
        peaks.append((float(st["duration_s"]), r["peak_mib"]))
        g = r.get("grade") or {}
        if g and g.get("alignment") != "origin":  # the targets are on the NPP loop, not one leg of it
            graded.append((float(st["duration_s"]), g, st["duration_s"] / r["wall_s"]))
        origin = g.get("alignment") == "origin"
        acc = (f"{100 * g['ape_m']:.2f} cm{' (†)' if origin else ''} | {100 * g['map_median_m']:.2f} cm"
               if g else "— | —")
        rows.append(f"| {st['duration_s']:.0f} s | {st['points_used'] / 1e6:.1f} M | {st['nodes']} | "
                    f"{st['map_points'] / 1e6:.2f} M | **{r['peak_mib']:.0f} MiB** | {r['sampled_mib']:.0f} MiB | "
                    f"{r['wall_s']:.0f} s | {st['duration_s'] / r['wall_s']:.1f}× | {r['cpu_s']:.0f} s | {acc} | "
                    f"{r['load_before']} → {r['load_after']} | {gen:.0f} s | {r['measured_utc']} |")
        profiles.append(f"- {st['duration_s']:.0f} s: " + ", ".join(f"{name} {mib:.0f} MiB at {t:.0f} s"
                                                                     for name, t, mib in r["phases"]))
    stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    (d0, m0), (d1, m1) = min(peaks), max(peaks)
    slope = (m1 - m0) / (d1 - d0) if d1 > d0 else float("nan")
    hour = next((m for d, m in peaks if d >= 3590), None)
    if hour is not None:
        target = f"| 16 | peak RSS of `map` for a 1 h run ≤ 3 GiB | {hour / 1024:.2f} GiB (run) | {status(hour <= 3072)} |"
    else:
        est = m1 + slope * (3600 - d1)
        target = (f"| 16 | peak RSS of `map` for a 1 h run ≤ 3 GiB | {est / 1024:.2f} GiB extrapolated linearly from "
                  f"{d0:.0f}–{d1:.0f} s; the 1 h run was not made | measured |")
    for d, g, rt in graded:  # issue 16: the NPP loop's accuracy and speed held with the streamed map
        target += (f"\n| 16 | {d:.0f} s run: APE ≤ 5 cm | {100 * g['ape_m']:.2f} cm | {status(g['ape_m'] <= 0.05)} |"
                   f"\n| 16 | {d:.0f} s run: map-to-truth median ≤ 2 cm | {100 * g['map_median_m']:.2f} cm | "
                   f"{status(g['map_median_m'] <= 0.02)} |"
                   f"\n| 16 | {d:.0f} s run: ≥ 5× real time | {rt:.1f}× | {status(rt >= 5.0)} |")
    return f"""{RSS_SECTION} (issue 16, item 4), measured {stamp}

`python benchmarks/bench_mapping.py --rss {",".join(f"{s:g}" for s in lengths)}`: `mirrorlidar map map.yaml -o OUT`
in its own process on `simulate mapping --seconds S` (EKF trajectory source, the config `simulate
mapping` writes: decimate 2, 1.5 m submaps, map voxel 0.05 m; runs beyond the scene's 602 s loop
drive it again). Peak RSS is the kernel's high-water mark of the process (ru_maxrss, what
`/usr/bin/time -v` prints), checked by psutil sampling every 0.2 s. Machine: {machine()}; load
average 1/5/15 min before → after each run (above 2, other jobs shared the 2 cores: wall times are
inflated, RSS is not). Accuracy of the same runs: APE of `trajectory_tum.txt` against the
simulator's truth (SE(3) alignment), and the median distance of {GRADE_POINTS:,} random map points
(all when fewer) to the scene's true surfaces; "real time" is the run's length over the wall time.
(†): the run is one straight leg of the loop, where an SE(3) alignment is undetermined; its APE is
after aligning the first poses only, so a heading error at the start grows into it (not a target).

| run | returns used | nodes | map points | peak RSS | sampled peak | wall | real time | CPU | APE (SE(3)) | map → truth median | load | simulation | at |
|---|---|---|---|---|---|---|---|---|---|---|---|---|---|
{chr(10).join(rows)}

Growth of the peak with the run: {slope:.3f} MiB per second of run between {d0:.0f} s and {d1:.0f} s (before
this step, with the submaps on disk but the map held whole: 1.8 MiB/s, 832 MiB at 150 s; before that
6.4 MiB/s, 4.5 GB at 602 s).

RSS reached by the end of each phase (the command's stderr lines, sampled):
{chr(10).join(profiles)}

### Targets

| issue | target | measured | status |
|---|---|---|---|
{target}
"""


def _replace_section(path: Path, section: str) -> None:
    text = path.read_text(encoding="utf-8") if path.is_file() else ""
    start = text.find(RSS_SECTION)
    if start < 0:
        text = text.rstrip() + "\n\n" + section
    else:
        end = text.find("\n### ", start + len(RSS_SECTION))
        while end >= 0 and text.startswith("\n### Targets", end):  # the section's own targets table
            end = text.find("\n### ", end + 1)
        text = text[:start] + section.rstrip() + ("\n" + text[end:] if end >= 0 else "\n")
    path.write_text(text, encoding="utf-8")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rss", default=None, help="Run lengths (s), comma-separated: peak RSS of `map` only.")
    ap.add_argument("--rss-dir", default="/tmp/mirrorlidar_bench_rss")
    ap.add_argument("--keep", action="store_true", help="Keep the simulated runs of --rss.")
    ap.add_argument("--reuse", action="store_true", help="With --rss: reuse runs measured before (rss_<S>.json).")
    ap.add_argument("--data", default="/tmp/mirrorlidar_bench_mapping")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--regen", action="store_true")
    ap.add_argument("--only-data", action="store_true")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    if args.rss:
        from benchmarks._common import RESULTS_DIR

        folder = Path(args.rss_dir)
        folder.mkdir(parents=True, exist_ok=True)
        section = rss_benchmark([float(v) for v in args.rss.split(",")], folder, args.keep, args.reuse)
        _replace_section(RESULTS_DIR / "mapping.md", section)
        print(section)
        return
    data = Path(args.data)
    from toolkit.sim.mapping_dataset import MappingDatasetConfig, write_mapping_dataset
    from toolkit.sim.scenes import build_scene

    t0 = time.perf_counter()
    if args.regen or not (data / "manifest.json").exists():
        write_mapping_dataset(data, seed=0, cfg=MappingDatasetConfig(vlp16=False))
    gen_s = time.perf_counter() - t0
    # the VLP-16 (300 000 points/s) is simulated on a shortened loop only, for the comparison
    short = data.parent / (data.name + "_vlp16")
    if args.regen or not (short / "manifest.json").exists():
        write_mapping_dataset(short, seed=0, cfg=MappingDatasetConfig(vlp16=True, waypoints=SHORT_LOOP))
    if args.only_data:
        return
    manifest = json.loads((data / "manifest.json").read_text())
    duration = float(manifest["parameters"]["seconds"])
    length = float(manifest["parameters"]["path_length_m"])
    scene = build_scene("npp", seed=0)
    truth = _load_traj(data / "truth_tum.txt")
    a = np.loadtxt(data / "odometry_filtered.csv", delimiter=",", skiprows=1)
    from toolkit.unwarp import Trajectory

    ape_ekf = ape_rmse_interpolated(Trajectory.from_tum(a), truth)

    main_cfg, _ = _configs(data, vlp16=False)
    short_cfg, short_vlp_cfg = _configs(short, vlp16=True)
    # main mode, repeated for timing (load average before each run, the machine is shared)
    times, loads = [], []
    out_main = data / "out_ekf"
    for _ in range(args.runs):
        loads.append(_load())
        times.append(_run(main_cfg, out_main))
    loads.append(_load())
    main = _grade(data, out_main, scene)
    # KISS-ICP lidar-only odometry (+ the same graph), once
    kiss_cfg = data / "map_kiss_bench.yaml"
    kiss_cfg.write_text(main_cfg.read_text().replace("  source: csv ", "  source: kiss_icp "))
    t_k = _run(kiss_cfg, data / "out_kiss")
    kiss = _grade(data, data / "out_kiss", scene)
    # KISS-ICP alone (no gyro rotation prediction), once
    lo_cfg = data / "map_kiss_lidar_bench.yaml"
    lo_cfg.write_text(main_cfg.read_text().replace("  source: csv ", "  kiss_gyro: false\n  source: kiss_icp "))
    t_lo = _run(lo_cfg, data / "out_kiss_lidar")
    kiss_lo = _grade(data, data / "out_kiss_lidar", scene)
    # VLP-16 stream vs the mirror rig on the shortened loop, both with the EKF
    t_v = _run(short_vlp_cfg, short / "out_vlp16")
    vlp = _grade(short, short / "out_vlp16", scene)
    t_s = _run(short_cfg, short / "out_mirror")
    mir_short = _grade(short, short / "out_mirror", scene)
    short_m = json.loads((short / "manifest.json").read_text())["parameters"]
    rss_gb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20

    med = statistics.median(times)
    rt = duration / med
    ok = lambda c: "met" if c else "**not met**"  # noqa: E731
    rows = [
        ("EKF odometry alone (robot_localization-like)", ape_ekf, None, None, "—"),
        ("EKF + NDT factor graph (Livox + mirror)", main["ape_m"], main["map_median_m"], main["map_p90_m"], f"{med:.1f} s"),
        ("KISS-ICP (+ gyro) + graph (Livox + mirror)", kiss["ape_m"], kiss["map_median_m"], kiss["map_p90_m"], f"{t_k:.1f} s"),
        ("KISS-ICP lidar-only + graph (Livox + mirror)", kiss_lo["ape_m"], kiss_lo["map_median_m"], kiss_lo["map_p90_m"],
         f"{t_lo:.1f} s"),
    ]
    short_rows = [
        ("EKF + NDT factor graph (Livox + mirror)", mir_short["ape_m"], mir_short["map_median_m"],
         mir_short["map_p90_m"], f"{t_s:.1f} s"),
        ("EKF + NDT factor graph (VLP-16)", vlp["ape_m"], vlp["map_median_m"], vlp["map_p90_m"], f"{t_v:.1f} s"),
    ]
    lines = ["| mode | APE RMSE (SE(3)-aligned) | map→truth median | map→truth p90 | mapping wall time |",
             "|---|---|---|---|---|"]
    def f(v):
        return "—" if v is None else f"{100 * v:.2f} cm"

    for name, ape, mmed, p90, wall in rows:
        lines.append(f"| {name} | {f(ape)} | {f(mmed)} | {f(p90)} | {wall} |")
    short_lines = lines[:2] + [f"| {n} | {f(a)} | {f(m)} | {f(p)} | {w} |" for n, a, m, p, w in short_rows]
    body = f"""
Simulated NPP hall run (`mirrorlidar simulate mapping`, seed 0): {length:.1f} m closed loop in
{duration:.1f} s (Husky at 0.5 m/s with stops and turns), {manifest['parameters']['n_points']:,} rig returns;
dataset generation {gen_s:.0f} s (0 = reused). Mapping with the config `simulate mapping` writes
(decimate 2, 1.5 m submaps, NDT 2.0/1.0 m, loop radius 5 m, roll/pitch priors from the IMU
accelerometer averaged over each node's span; KISS-ICP on frames of 2 mirror revolutions with the
IMU gyro as its rotation prediction).

{chr(10).join(lines)}

Main mode: {main['nodes']} nodes, {main['ndt_accepted']} NDT factors accepted, {main['ndt_rejected']} rejected,
{main['loops']} loop closures; stage seconds (last run): {json.dumps({k: round(v, 1) for k, v in main['seconds'].items()})}.
KISS-ICP mode: {kiss['nodes']} nodes, {kiss['ndt_accepted']} accepted, {kiss['ndt_rejected']} rejected,
{kiss['loops']} loops.

VLP-16 beside the mirror rig on a shortened loop ({short_m['path_length_m']:.1f} m, {short_m['seconds']:.0f} s;
the VLP-16's 300 000 points/s make the full loop too slow to simulate here), same EKF, same options:

{chr(10).join(short_lines)}

VLP-16: {vlp['nodes']} nodes, {vlp['ndt_accepted']} accepted, {vlp['loops']} loops.

Targets (issue 6), full run:
- APE RMSE ≤ 5 cm: {100 * main['ape_m']:.2f} cm — {ok(main['ape_m'] <= 0.05)}
- ≥ 5× better than the EKF alone: {ape_ekf / main['ape_m']:.1f}× — {ok(ape_ekf >= 5 * main['ape_m'])}
- map-to-truth-surface median ≤ 2 cm: {100 * main['map_median_m']:.2f} cm — {ok(main['map_median_m'] <= 0.02)}
- mapping ≥ 5× real time: {rt:.1f}× ({duration:.0f} s of data in {med:.1f} s, median of {args.runs} runs,
  min–max {min(times):.1f}–{max(times):.1f} s, wall clock on a shared 2-core machine; load average
  1/5/15 min before each run and after the last: {", ".join(loads)}) — {ok(rt >= 5)}

Peer: KISS-ICP odometry (frames of 2 whole mirror revolutions, gyro rotation prior), with the same NDT graph on
top — {100 * kiss['ape_m']:.1f} cm APE, map median {100 * kiss['map_median_m']:.2f} cm. KISS-ICP alone
(lidar only, no gyro) — {100 * kiss_lo['ape_m']:.1f} cm APE: after a straight run its constant-velocity
prediction has no rotation, and a turn in place turns the robot 17° per 0.6 s mirror revolution, out
of ICP's reach; it followed 16° of the first 90° turn (frame-by-frame against the truth).
Peak RSS of the benchmark process {rss_gb:.1f} GiB.

Where the error was (issue 6 analysis, same dataset): the sensor floor — points unwarped with the
TRUE trajectory, no graph, 0.05 m map voxel — is a median of 0.51 cm (p90 1.62 cm; raw points
0.48 cm); the EKF's unwarping inside a submap adds little once the node poses are right (EKF-
unwarped submaps placed at the true node poses: 0.56 cm). The 3.63 cm of the previous version
(one AHRS sample per node as roll/pitch prior) was a rigid tilt/yaw of an internally consistent
graph (after an oracle rigid alignment of the nodes to the truth: 0.73 cm): its tilt equalled the
mean AHRS error of its 190 samples (−0.086°/−0.041°, 9 cm of height at 100 m). Averaging all
AHRS samples halves it; the accelerometer (specific force minus the trajectory's acceleration)
has a mean tilt error < 0.001° here — the simulated accelerometer has white noise and no bias,
so on a real IMU its bias (1 mg ≈ 0.06°) would set the limit instead.
"""
    path = write_results("mapping", "Mapping: unwarping, submaps, NDT + GTSAM graph (`map`)", body)
    print(path.read_text())


if __name__ == "__main__":
    main()
