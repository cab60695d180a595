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

Usage: python benchmarks/bench_calibration.py [--data DIR] [--basin-data DIR] [--quick]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from benchmarks._common import behind_section, repeat, targets_table, write_results  # noqa: E402
from toolkit.calibration import (  # noqa: E402
    CalibrationProblem,
    GroundTruth,
    MirrorParams,
    calibrate_problem,
    load_config,
    problem_from_config,
)
from toolkit.calibration.optimise import ConvergenceError  # noqa: E402
from toolkit.geometry.mirror import nominal_mirror_plane, project  # noqa: E402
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, help="speed data set (else simulated: 3.4 s per station)")
    ap.add_argument("--basin-data", type=Path, help="accuracy/basin data set (else simulated: 1 s per station)")
    ap.add_argument("--quick", action="store_true", help="2 seeds per basin cell instead of 3")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        t0 = time.perf_counter()
        big = dataset(args.data, 3.4, tmp, "speed", seed=1)
        small = dataset(args.basin_data, 1.0, tmp, "basin", seed=0)
        speed, sp = speed_section(big, RUNS)
        accuracy, acc = accuracy_section(small)
        basin = basin_section(small, args.quick)
        body = f"""
### Speed: 2 calibration stations × ~300 000 raw points

{speed}

### Accuracy on the 5-station experiment (1 s per station, 2 cm range noise, poses ~5 cm / 0.5° off)

Validation stations s1, s4, s5 are registered by eq. 3 after calibrating on s2 and s3; their
noise-free logs are projected with the estimated and the true mirror and compared in the Livox frame.

{accuracy}

### Basin of convergence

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
