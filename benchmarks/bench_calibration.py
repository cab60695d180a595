"""Calibration (eq. 13) speed, accuracy and basin of convergence on the simulated parking experiment.

* Speed (issue 5 target ≤ 10 s): `calibrate_problem` on the two calibration stations of a
  `simulate calibration` data set with ~300 000 raw points per station (3.4 s of capture each),
  ground-truth KD-tree build, azimuth search, decimation and all iterations included, files
  already loaded; median of 5 runs after a warm-up, time per iteration from the history.
  Peer: the paper's open-source C++ calibrator, ~85 s for its 50 iterations on such data
  (figure quoted by issue 5; it is not built or run here).
* Accuracy: noise-free validation logs projected with the result vs the true mirror (Livox
  frame) and station position errors, for both mirror models and both residuals.
* Basin: initial station poses moved by d metres and turned by a degrees in random directions
  (3 seeds each), and the initial mirror's tilt off by t degrees (the true azimuth otherwise;
  t = "search" means no initial mirror: nominal design + azimuth search). A run "converges"
  when the validation RMS ≤ 2 mm and both calibration stations are within 3 mm.

* Issue 17 (real rig): the speed with rough initial poses (1 m / 30° off) and with none; the
  accuracy on data with encoder harmonics (0.05° first, 0.02° second) with and without the
  harmonic model; and the basin of the initial pose search: success rate over 10 random initial
  poses per cell at 0.5, 1, 2 m and 10°, 30°, 90°, 180° of heading (success: both calibration
  stations within 0.1 m and 2° of the truth after the search, where the fine solver takes over),
  with the time of the search; and the success rate without any initial pose over 10 seeds
  (the world turned and shifted at random per seed), with wall and CPU time and the load.

Usage: python benchmarks/bench_calibration.py [--data DIR] [--basin-data DIR] [--quick] [--skip-basin]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from benchmarks._common import behind_section, cpu_seconds, repeat, targets_table, write_results  # noqa: E402
from toolkit.calibration import (  # noqa: E402
    CalibrationProblem,
    GroundTruth,
    MirrorParams,
    calibrate_problem,
    load_config,
    problem_from_config,
)
from toolkit.calibration.optimise import ConvergenceError  # noqa: E402
from toolkit.errors import InputError  # noqa: E402
from toolkit.geometry.mirror import nominal_mirror_plane, project  # noqa: E402
from toolkit.geometry.tait_bryan import rot_z  # noqa: E402
from toolkit.io.calibration_file import load_calibration  # noqa: E402
from toolkit.io.csvlog import read_log  # noqa: E402
from toolkit.sim.calibration_dataset import (  # noqa: E402
    CalibrationDatasetConfig,
    perturb_pose,
    simulate_calibration,
)

RUNS = 5

NOTES = """Notes
- Times are wall clock on a shared 2-core machine; the load line at the top says how many other
  processes competed (runs here at a load of ~10 took roughly 3× as long as at ~3, and 4× as long
  as on a quiet machine). Most of an iteration is SciPy KD-tree work (nearest partners and the
  k-NN normals of new partners).
- The paper-model rows are graded against the physical truth in the Livox frame: eq. 11 as
  printed places every point 2·P_int (~0.25 m) away from where the physics puts it, so its
  Livox-frame error is large by construction; its residual RMS shows how much worse it fits.
- Point-to-point (the paper's residual) is slower to converge (the iteration cap of 50 is hit)
  and less precise than point-to-plane against TLS normals, as the issue expected.
- Tilt columns: the given initial mirror is first refined by the NN-score search over tilt and
  azimuth (`refine_initial`, default on) before the solver starts."""


def dataset(path: Path | None, seconds: float, tmp: Path, name: str, seed: int) -> Path:
    if path is not None:
        return path
    out = tmp / name
    cfg = CalibrationDatasetConfig(seconds_per_station=seconds, write_e57=False, write_truth_tables=False)
    simulate_calibration(out, seed=seed, cfg=cfg)
    return out


class Grader:
    """Truth of a simulated data set: Livox-frame errors of the exact validation logs, poses."""

    def __init__(self, data: Path):
        self.truth = load_calibration(data / "truth.json")
        self.exact = []
        for name in self.truth.model_extra["validation_stations"]:
            ex = read_log(data / "exact" / f"station{name[1:]}.csv")
            raw = np.column_stack([ex["x"], ex["y"], ex["z"]])
            P = project(raw, ex["angle"], np.array(self.truth.mirror_plane), self.truth.axis_pose())
            self.exact.append((raw, ex["angle"], P))

    def livox(self, res) -> tuple[float, float]:
        from toolkit.geometry.mirror import axis_pose

        e = np.concatenate([np.linalg.norm(project(raw, th, res.mirror_plane, axis_pose(*res.axis), res.model) - P,
                                           axis=1) for raw, th, P in self.exact])
        return float(np.sqrt(np.mean(e**2))), float(np.percentile(e, 95))

    def stations(self, res) -> float:
        return max(float(np.linalg.norm(s.pose[:3, 3] - self.truth.station_pose(s.name)[:3, 3]))
                   for s in res.calibration_stations())


def truth_tilted(truth, tilt_off_deg: float) -> MirrorParams:
    """The true mirror with its tilt changed by `tilt_off_deg` (azimuth and axis crossing kept)."""
    n = np.array(truth.mirror_plane[:3])
    az = float(np.arctan2(n[2], n[1]))
    tilt = 90.0 - np.degrees(np.arccos(-n[0]))
    dist = -truth.mirror_plane[3] / n[0]
    return MirrorParams(nominal_mirror_plane(az, tilt + tilt_off_deg, dist), [0, 0, 0, 0])


def speed_section(data: Path, runs: int) -> tuple[str, dict]:
    cfg = load_config(data / "calib.yaml")
    cfg.validation = []
    prob = problem_from_config(cfg)
    holder = {}

    def once():
        holder["res"] = calibrate_problem(prob, cfg.solver)

    stats = repeat(once, runs=runs, warmup=1)
    res = holder["res"]
    its = np.array([h.seconds for h in res.history])
    n_raw = [len(s.raw) for s in prob.stations]
    met = "met" if stats["median"] <= 10.0 else "**not met**"
    lines = [
        "| measure | value |", "|---|---|",
        f"| raw points per station | {', '.join(f'{n:,}' for n in n_raw)} |",
        f"| ground-truth points | {len(prob.ground_truth):,} |",
        f"| wall time, median (min–max) of {stats['runs']} | {stats['median']:.2f} s "
        f"({stats['min']:.2f}–{stats['max']:.2f}) — target ≤ 10 s: {met} |",
        f"| CPU time, median (min–max) | {stats['cpu']:.2f} s ({stats['cpu_min']:.2f}–{stats['cpu_max']:.2f}) |",
        f"| iterations (last run) | {res.iterations} |",
        f"| time per iteration, median (min–max) | {np.median(its):.3f} s ({its.min():.3f}–{its.max():.3f}) |",
        "| steps of the last run | " + ", ".join(f"{k} {v:.2f} s" for k, v in res.timings.items()) + " |",
        f"| peer: the paper's C++ calibrator (-O3), 50 iterations | ~85 s quoted by issue 5 — it is not "
        f"installed on this machine, so it is **not measured in this run**; ratio to the quote ≈ "
        f"{85.0 / stats['median']:.1f}× |",
    ]
    return "\n".join(lines), stats


def accuracy_section(data: Path) -> tuple[str, dict]:
    cfg = load_config(data / "calib.yaml")
    grader = Grader(data)
    prob = problem_from_config(cfg)
    gt = GroundTruth.build(prob.ground_truth, cfg.solver.normal_knn)
    rows = ["| model | residual | RMS (mm) | validation Livox RMS / p95 (mm) | worst calibration station (mm) "
            "| iterations | time (s) |", "|---|---|---|---|---|---|---|"]
    for model in ("physical", "paper"):
        for residual in ("point_to_plane", "point_to_point"):
            prob.model = model
            solver = cfg.solver.model_copy(update={"residual": residual})
            res = calibrate_problem(prob, solver, ground_truth=gt)
            rms, p95 = grader.livox(res)
            if model == "physical" and residual == "point_to_plane":
                default = {"rms": rms, "p95": p95, "stations": grader.stations(res)}
            rows.append(f"| {model} | {residual} | {res.rms_m * 1000:.2f} | {rms * 1000:.2f} / {p95 * 1000:.2f} | "
                        f"{grader.stations(res) * 1000:.2f} | {res.iterations} | {res.seconds:.1f} |")
    return "\n".join(rows), default


def basin_section(data: Path, quick: bool) -> str:
    cfg = load_config(data / "calib.yaml")
    grader = Grader(data)
    base = problem_from_config(cfg)
    gt = GroundTruth.build(base.ground_truth, cfg.solver.normal_knn)
    truth = grader.truth
    offsets = [(0.05, 0.5), (0.1, 1.0), (0.2, 2.0), (0.5, 5.0)]
    tilts: list[float | str] = ["search", 1.0, 2.0, 3.0]
    seeds = [0, 1] if quick else [0, 1, 2]
    schedules = {"default [0.5, 0.3, 0.1]": list(cfg.solver.radius_m),
                 "wide [2, 1, 0.5, 0.3, 0.1]": [2.0, 1.0, 0.5, 0.3, 0.1]}
    out = []
    for label, radii in schedules.items():
        solver = cfg.solver.model_copy(update={"radius_m": radii})
        header = "| pose offset | " + " | ".join(f"tilt {t}" + ("" if t == "search" else "°") for t in tilts) + " |"
        rows = [f"Radius schedule {label}: converged runs / seeds (median validation RMS, mm)", "",
                header, "|---|" + "---|" * len(tilts)]
        for d, a in offsets:
            cells = []
            for t in tilts:
                ok, rmss = 0, []
                for seed in seeds:
                    rng = np.random.default_rng(1000 + seed)
                    stations = []
                    for st in base.stations:
                        T = perturb_pose(truth.station_pose(st.name), d, a, rng)
                        stations.append(type(st)(st.name, st.raw, st.theta, T))
                    initial = None if t == "search" else truth_tilted(truth, float(t))
                    prob = CalibrationProblem(base.ground_truth, stations, [], initial=initial)
                    try:
                        res = calibrate_problem(prob, solver, ground_truth=gt)
                    except ConvergenceError:  # lost its correspondences: diverged
                        rmss.append(np.inf)
                        continue
                    rms, _ = grader.livox(res)
                    rmss.append(rms)
                    ok += int(rms <= 2e-3 and grader.stations(res) <= 3e-3)
                med = np.median(rmss) * 1000
                cells.append(f"{ok}/{len(seeds)} ({med:.1f})" if np.isfinite(med) else f"{ok}/{len(seeds)} (diverged)")
            rows.append(f"| {d:g} m / {a:g}° | " + " | ".join(cells) + " |")
        out.append("\n".join(rows))
    return "\n\n".join(out)


def rough_pose(T: np.ndarray, offset_m: float, heading_deg: float, rng: np.random.Generator) -> np.ndarray:
    """T moved `offset_m` horizontally and turned `heading_deg` about the vertical (random signs)."""
    u = rng.normal(size=2)
    u /= np.linalg.norm(u)
    a = np.radians(heading_deg) * rng.choice([-1.0, 1.0])
    out = T.copy()
    out[:3, :3] = rot_z(a) @ T[:3, :3]
    out[:3, 3] += [offset_m * u[0], offset_m * u[1], 0.0]
    return out


def rough_speed_section(data: Path, runs: int) -> tuple[str, dict]:
    """2 stations × ~300 k points with poses 1 m / 30° off, and with none."""
    cfg = load_config(data / "calib.yaml")
    base = problem_from_config(cfg)
    truth = load_calibration(data / "truth.json")
    out = {}
    for label, offset in (("rough (1 m / 30°)", (1.0, 30.0)), ("none", None)):
        times, cpus, loads, ok, search_t = [], [], [], 0, []
        n = runs if offset is not None else 2
        for k in range(n):
            rng = np.random.default_rng(500 + k)
            stations = [type(st)(st.name, st.raw, st.theta, None if offset is None else
                                 rough_pose(truth.station_pose(st.name), *offset, rng)) for st in base.stations]
            prob = CalibrationProblem(base.ground_truth, stations, [])
            loads.append(os.getloadavg()[0])
            t0, c0 = time.perf_counter(), cpu_seconds()
            try:
                res = calibrate_problem(prob, cfg.solver.model_copy(update={"seed": k}))
                err = max(float(np.linalg.norm(s.pose[:3, 3] - truth.station_pose(s.name)[:3, 3]))
                          for s in res.calibration_stations())
                ok += int(err <= 3e-3)
                search_t.append(res.timings.get("pose_search", np.nan))
            except (ConvergenceError, InputError) as exc:
                print(f"{label}: {exc}", file=sys.stderr)
            times.append(time.perf_counter() - t0)
            cpus.append(cpu_seconds() - c0)
        out[label] = {"median": float(np.median(times)), "min": float(min(times)), "max": float(max(times)),
                      "cpu": float(np.median(cpus)), "load": float(np.median(loads)),
                      "ok": ok, "runs": n, "search": float(np.nanmedian(search_t)) if search_t else float("nan")}
    lines = ["| initial poses | wall time, median (min–max) | CPU time (median) | load (1 min) at start | "
             "of it the pose search (median wall) | stations within 3 mm |", "|---|---|---|---|---|---|"]
    for label, v in out.items():
        lines.append(f"| {label} | {v['median']:.2f} s ({v['min']:.2f}–{v['max']:.2f}) over {v['runs']} | "
                     f"{v['cpu']:.2f} s | {v['load']:.1f} | {v['search']:.2f} s | {v['ok']}/{v['runs']} runs |")
    return "\n".join(lines), out


def turned(rng: np.random.Generator) -> np.ndarray:
    """A random rigid motion G (4,4) of the world: any heading, a shift of up to 20 m."""
    G = np.eye(4)
    G[:3, :3] = rot_z(rng.uniform(0, 2 * np.pi))
    G[:3, 3] = [*rng.uniform(-20, 20, 2), rng.uniform(-1, 1)]
    return G


def no_pose_section(data: Path, seeds: int) -> tuple[str, dict]:
    """Success rate without any initial pose (issue 17 (b)): the harmonics data set, every station
    (calibration and validation) without pose_tait_bryan, the world turned and shifted at random
    per seed (ground truth and true poses; the logs stay), the solver's seed varied too."""
    from toolkit.io.calibration_file import MirrorCalibration

    cfg = load_config(data / "calib.yaml")
    truth = load_calibration(data / "truth.json")
    base = problem_from_config(cfg)
    exact = []
    for name in truth.model_extra["validation_stations"]:
        ex = read_log(data / "exact" / f"station{name[1:]}.csv")
        raw = np.column_stack([ex["x"], ex["y"], ex["z"]])
        exact.append((raw, ex["angle"], truth.project(raw, ex["angle"])))
    rows = ["| seed | world heading (°) | result | validation Livox RMS / p95 (mm) | worst calibration station (mm) | "
            "worst validation station (mm) | upright margins s2, s3 | wall (s) | CPU (s) | load |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    ok, walls, cpus = 0, [], []
    for k in range(seeds):
        rng = np.random.default_rng(2000 + k)
        G = turned(rng)
        gt = base.ground_truth @ G[:3, :3].T + G[:3, 3]
        strip = [type(st)(st.name, st.raw, st.theta, None, st.t) for st in base.stations]
        vstrip = [type(st)(st.name, st.raw, st.theta, None, st.t) for st in base.validation]
        prob = CalibrationProblem(gt, strip, vstrip, encoder_harmonics=base.encoder_harmonics)
        solver = cfg.solver.model_copy(update={"voxel_m": 0.05, "seed": k})
        load = os.getloadavg()[0]
        t0, c0 = time.perf_counter(), cpu_seconds()
        heading = float(np.degrees(np.arctan2(G[1, 0], G[0, 0])))
        try:
            res = calibrate_problem(prob, solver)
        except (ConvergenceError, InputError) as exc:
            walls.append(time.perf_counter() - t0)
            cpus.append(cpu_seconds() - c0)
            rows.append(f"| {k} | {heading:.0f} | failed: {str(exc)[:120]} | - | - | - | - | {walls[-1]:.1f} | "
                        f"{cpus[-1]:.1f} | {load:.1f} |")
            continue
        walls.append(time.perf_counter() - t0)
        cpus.append(cpu_seconds() - c0)
        calib = MirrorCalibration.model_validate(res.to_calibration().model_dump())
        e = np.concatenate([np.linalg.norm(calib.project(raw, th) - P, axis=1) for raw, th, P in exact])
        rms, p95 = float(np.sqrt(np.mean(e**2))), float(np.percentile(e, 95))
        err = {s.name: float(np.linalg.norm(s.pose[:3, 3] - (G @ truth.station_pose(s.name))[:3, 3]))
               for s in res.stations.values()}
        cal = max(err[s.name] for s in res.calibration_stations())
        val = max(v for n, v in err.items() if res.stations[n].role == "validation")
        good = rms <= 2e-3 and p95 <= 4e-3 and cal <= 3e-3
        ok += int(good)
        ups = res.pose_searches["calibration"].stations
        margins = ", ".join(f"{(ups[n].global_search or {}).get('margin', float('nan')):.2f}" for n in ("s2", "s3"))
        rows.append(f"| {k} | {heading:.0f} | {'ok' if good else '**missed**'} | {rms * 1000:.2f} / {p95 * 1000:.2f} | "
                    f"{cal * 1000:.2f} | {val * 1000:.2f} | {margins} | {walls[-1]:.1f} | {cpus[-1]:.1f} | {load:.1f} |")
    return "\n".join(rows), {"ok": ok, "runs": seeds, "wall": float(np.median(walls)), "cpu": float(np.median(cpus))}


def harmonics_section(data: Path) -> tuple[str, dict]:
    """Validation accuracy on data with encoder harmonics, with and without the harmonic model."""
    from toolkit.io.calibration_file import MirrorCalibration

    cfg = load_config(data / "calib.yaml")
    truth = load_calibration(data / "truth.json")
    prob = problem_from_config(cfg)
    gt = GroundTruth.build(prob.ground_truth, cfg.solver.normal_knn)
    exact = []
    for name in truth.model_extra["validation_stations"]:
        ex = read_log(data / "exact" / f"station{name[1:]}.csv")
        raw = np.column_stack([ex["x"], ex["y"], ex["z"]])
        exact.append((raw, ex["angle"], truth.project(raw, ex["angle"])))
    rows = ["| harmonics K | voxel (m) | residual RMS (mm) | validation Livox RMS / p95 (mm) | worst calibration "
            "station (mm) | estimated a1 b1 a2 b2 (°) |", "|---|---|---|---|---|---|"]
    out = {}
    for K, voxel in ((0, 0.05), (2, 0.05), (2, 0.1)):
        prob.encoder_harmonics = K
        solver = cfg.solver.model_copy(update={"voxel_m": voxel})
        res = calibrate_problem(prob, solver, ground_truth=gt)
        calib = MirrorCalibration.model_validate(res.to_calibration().model_dump())
        e = np.concatenate([np.linalg.norm(calib.project(raw, th) - P, axis=1) for raw, th, P in exact])
        rms, p95 = float(np.sqrt(np.mean(e**2))), float(np.percentile(e, 95))
        worst = max(float(np.linalg.norm(s.pose[:3, 3] - truth.station_pose(s.name)[:3, 3]))
                    for s in res.calibration_stations())
        out[(K, voxel)] = {"rms": rms, "p95": p95, "stations": worst, "residual": res.rms_m}
        h = " ".join(f"{v:.4f}" for v in np.degrees(res.encoder_harmonics)) or "-"
        rows.append(f"| {K} | {voxel:g} | {res.rms_m * 1000:.2f} | {rms * 1000:.2f} / {p95 * 1000:.2f} | "
                    f"{worst * 1000:.2f} | {h} |")
    return "\n".join(rows), out


def search_basin_section(data: Path, seeds: int) -> tuple[str, dict]:
    """Success rate and time of the joint pose search from random rough poses."""
    from toolkit.calibration.initial_poses import SearchContext, search_calibration_poses, station_sample
    from toolkit.geometry.se3 import log_so3

    cfg = load_config(data / "calib.yaml")
    base = problem_from_config(cfg)
    truth = load_calibration(data / "truth.json")
    gt = GroundTruth.build(base.ground_truth, cfg.solver.normal_knn)
    offsets, headings = (0.5, 1.0, 2.0), (10.0, 30.0, 90.0, 180.0)
    rows = ["| offset | " + " | ".join(f"{h:g}°" for h in headings) + " |", "|---|" + "---|" * len(headings)]
    times: list[float] = []
    out = {}
    for d in offsets:
        cells = []
        for h in headings:
            solver = cfg.solver.model_copy(update={"heading_range_deg": 45.0 if h <= 30 else 180.0})
            ctx = SearchContext(gt, solver)
            ok, cell_t = 0, []
            for k in range(seeds):
                rng = np.random.default_rng(10_000 + 100 * k + int(h))
                samples = [station_sample(st.name, st.raw, st.theta,
                                          rough_pose(truth.station_pose(st.name), d, h, rng), solver, rng)
                           for st in base.stations]
                t0 = time.perf_counter()
                srch = search_calibration_poses(ctx, samples, base.model, solver.nominal_tilt_deg,
                                                solver.nominal_distance_m, np.zeros(4), None)
                cell_t.append(time.perf_counter() - t0)
                good = True
                for st in base.stations:
                    T, Tt = srch.poses[st.name], truth.station_pose(st.name)
                    da = np.degrees(np.linalg.norm(log_so3(T[:3, :3] @ Tt[:3, :3].T)))
                    good &= bool(np.linalg.norm(T[:3, 3] - Tt[:3, 3]) <= 0.1 and da <= 2.0)
                ok += int(good)
            times += cell_t
            out[(d, h)] = ok / seeds
            cells.append(f"{ok}/{seeds} ({np.median(cell_t):.1f} s)")
        rows.append(f"| {d:g} m | " + " | ".join(cells) + " |")
    return "\n".join(rows), {"cells": out, "median_s": float(np.median(times)), "max_s": float(max(times))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, help="speed data set (else simulated: 3.4 s per station)")
    ap.add_argument("--basin-data", type=Path, help="accuracy/basin data set (else simulated: 1 s per station)")
    ap.add_argument("--quick", action="store_true", help="2 seeds per basin cell instead of 3")
    ap.add_argument("--skip-basin", action="store_true", help="leave out the issue-5 basin tables (slow)")
    ap.add_argument("--search-seeds", type=int, default=10, help="initial poses per cell of the search basin")
    ap.add_argument("--no-pose-seeds", type=int, default=10, help="seeds of the no-initial-pose success rate")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        t0 = time.perf_counter()
        big = dataset(args.data, 3.4, tmp, "speed", seed=1)
        small = dataset(args.basin_data, 1.0, tmp, "basin", seed=0)
        harm_data = tmp / "harmonics"
        simulate_calibration(harm_data, seed=0, cfg=CalibrationDatasetConfig(
            seconds_per_station=1.0, write_e57=False, write_truth_tables=False, write_pcap=False,
            encoder_harmonics_deg=(0.05, 0.03, 0.01, -0.02)))
        no_pose, npz = no_pose_section(harm_data, args.no_pose_seeds)
        speed, sp = speed_section(big, RUNS)
        rough_speed, rs = rough_speed_section(big, 3)
        harmonics, hm = harmonics_section(harm_data)
        search_basin, sb = search_basin_section(small, args.search_seeds)
        accuracy, acc = accuracy_section(small)
        basin = ("(not run this time: `--skip-basin`; see the git history of this file for the last tables)"
                 if args.skip_basin else basin_section(small, args.quick))
        body = f"""
### Speed: 2 calibration stations × ~300 000 raw points

{speed}

### Accuracy on the 5-station experiment (1 s per station, 2 cm range noise, poses ~5 cm / 0.5° off)

Validation stations s1, s4, s5 are registered by eq. 3 after calibrating on s2 and s3; their
noise-free logs are projected with the estimated and the true mirror and compared in the Livox frame.

{accuracy}

### Issue 17: rough or no initial poses (same 2 × ~300 k points, no initial mirror)

{rough_speed}

### Issue 17: no initial poses, success rate ({npz['ok']}/{npz['runs']} seeds)

The harmonics data set below (1 s per station, 2 cm noise, encoder harmonics 0.05°/0.03° and
0.01°/−0.02°, solver voxel 0.05 m); no station (calibration or validation) has a pose, no
initial mirror; per seed the world (ground truth and true poses) is turned to a random heading
and shifted up to 20 m, and the solver's seed changes. Success: validation RMS ≤ 2 mm and
p95 ≤ 4 mm (Livox frame, harmonics applied), calibration stations within 3 mm. Times are
the whole `calibrate_problem` (ground truth tree, checks, the searches of all 5 stations,
both solves); margins: best minus runner-up share of the points off the floor.

{no_pose}

### Issue 17: encoder harmonics (0.05°/0.03° first, 0.01°/−0.02° second; 1 s per station, 2 cm noise)

Same 5-station experiment simulated with the encoder's harmonic errors; calibrated on s2 and s3
with the harmonic model off (K = 0) and on (K = 2); the validation logs are projected with each
result (harmonics applied) and compared with the truth in the Livox frame.

{harmonics}

### Issue 17: basin of the initial pose search

The 1 s data set; both calibration stations' poses moved horizontally by the offset and turned
about the vertical by the heading (random signs), no initial mirror; the joint heading × azimuth
search alone (headings searched ±45° for the 10° and 30° columns, the full circle for 90° and
180°). Success: both stations within 0.1 m and 2° of the truth after the search. Cells: successes /
seeds (median search time).

{search_basin}

### Basin of convergence (issue 5)

Same data; stations' initial poses moved and turned in random directions; the initial mirror
is the true one with its tilt changed, or ("search") none at all. Success: validation RMS ≤ 2 mm
and calibration stations within 3 mm of the truth.

{basin}

Benchmark wall time {time.perf_counter() - t0:.0f} s.

{NOTES}
"""
        body += "\n" + targets_table([
            (5, "2 stations × 300 000 raw points calibrated in ≤ 10 s", f"{sp['median']:.2f} s "
             f"({sp['min']:.2f}–{sp['max']:.2f}), CPU {sp['cpu']:.2f} s", sp["median"] <= 10.0),
            (5, "validation points (Livox frame) RMS ≤ 2 mm (physical, point-to-plane, no initial mirror)",
             f"{acc['rms'] * 1000:.2f} mm", acc["rms"] <= 2e-3),
            (5, "validation points p95 ≤ 4 mm", f"{acc['p95'] * 1000:.2f} mm", acc["p95"] <= 4e-3),
            (5, "calibration station positions within 3 mm of the truth",
             f"worst {acc['stations'] * 1000:.2f} mm", acc["stations"] <= 3e-3),
            (5, "basin of convergence (0.5 m / 5°, tilt 3°) measured", "tables above", None),
            (17, "2 × 300 k points, poses 1 m / 30° off, ≤ 10 s", f"{rs['rough (1 m / 30°)']['median']:.2f} s (CPU "
             f"{rs['rough (1 m / 30°)']['cpu']:.2f} s), "
             f"{rs['rough (1 m / 30°)']['ok']}/{rs['rough (1 m / 30°)']['runs']} within 3 mm",
             rs["rough (1 m / 30°)"]["median"] <= 10.0 and rs["rough (1 m / 30°)"]["ok"] == rs["rough (1 m / 30°)"]["runs"]),
            (17, "2 × 300 k points, no initial poses, ≤ 60 s", f"{rs['none']['median']:.2f} s (CPU "
             f"{rs['none']['cpu']:.2f} s), {rs['none']['ok']}/{rs['none']['runs']} within 3 mm",
             rs["none"]["median"] <= 60.0 and rs["none"]["ok"] == rs["none"]["runs"]),
            (17, "no initial poses: validation RMS ≤ 2 mm / p95 ≤ 4 mm, stations within 3 mm (≥ 10 seeds)",
             f"{npz['ok']}/{npz['runs']} seeds (median {npz['wall']:.1f} s wall, {npz['cpu']:.1f} s CPU for 5 stations)",
             npz["ok"] == npz["runs"]),
            (17, "harmonics data: validation RMS ≤ 2 mm / p95 ≤ 4 mm (K = 2)",
             f"{hm[(2, 0.05)]['rms'] * 1000:.2f} / {hm[(2, 0.05)]['p95'] * 1000:.2f} mm (K = 0: "
             f"{hm[(0, 0.05)]['rms'] * 1000:.2f} / {hm[(0, 0.05)]['p95'] * 1000:.2f} mm)",
             hm[(2, 0.05)]["rms"] <= 2e-3 and hm[(2, 0.05)]["p95"] <= 4e-3),
            (17, "basin of the initial search measured (0.5–2 m × 10–180°, 10 seeds)",
             f"tables above; search {sb['median_s']:.1f} s median, {sb['max_s']:.1f} s max", None),
        ])
        behind = []
        if sp["median"] > 10.0:
            behind.append(f"calibration: {sp['median']:.1f} s for 2 × 300 k points, over the 10 s target at this "
                          "load; most of an iteration is SciPy KD-tree work (nearest partners and k-NN normals), "
                          "which slows with the competing jobs (CPU time above).")
        behind.append("calibration: the only peer (the paper's C++ calibrator) is not installed here, so its ratio "
                      "is against the figure quoted by issue 5, not a same-run measurement.")
        body += "\n\n" + behind_section(behind) + "\n"
        path = write_results("calibration", "Mirror calibration (`calibrate`, eq. 13)", body)
        print(path.read_text())


if __name__ == "__main__":
    main()
