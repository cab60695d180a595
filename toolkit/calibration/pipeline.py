"""Multi-view mirror calibration (eq. 13) and validation registration (eq. 3).

`calibrate_problem` reads like eq. 13:

0. initialise — config values, or the nominal mirror with the normal's azimuth searched;
1. decimate   — min range, voxel grid, keep the raw rows;
2. match      — nearest TLS point within a shrinking radius;
3. linearise  — point-to-point / point-to-plane residuals, analytic Jacobians, robust weights;
4. solve      — sparse arrowhead normal equations, Gauss-Newton or Levenberg–Marquardt;
5. update     — unit-normal plane, additive axis, left se(3) station poses;

then every validation station is registered with the calibration fixed (eq. 3, pose only)
and reported separately. `calibrate(config)` loads the config's files through `toolkit.io`.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from toolkit.calibration.config import CalibrationConfig, SolverConfig
from toolkit.calibration.correspondences import GroundTruth
from toolkit.calibration.decimate import range_mask, subsample, voxel_rows
from toolkit.calibration.initialise import MirrorSearch, design_from_plane, search_mirror
from toolkit.calibration.optimise import Observations, OptimiseOutcome, optimise
from toolkit.calibration.parameters import N_CALIB, N_POSE, MirrorParams
from toolkit.calibration.result import CalibrationResult, IterationRecord, StationResult
from toolkit.errors import InputError
from toolkit.geometry.mirror import COUNTS_PER_REV, project
from toolkit.geometry.tait_bryan import pose_from_tait_bryan

log = logging.getLogger(__name__)


@dataclass
class StationData:
    """A static station: raw Livox points (N,3), encoder angles (N,) and initial pose (4,4)."""

    name: str
    raw: np.ndarray
    theta: np.ndarray
    pose: np.ndarray

    def __post_init__(self) -> None:
        self.raw = np.asarray(self.raw, dtype=float).reshape(-1, 3)
        self.theta = np.asarray(self.theta, dtype=float).reshape(-1)
        self.pose = np.asarray(self.pose, dtype=float).reshape(4, 4)
        if len(self.raw) != len(self.theta):
            raise ValueError(f"station {self.name}: {len(self.raw)} points but {len(self.theta)} angles")


@dataclass
class CalibrationProblem:
    """Everything eq. 13 needs, as arrays: ground truth, stations, model, initial mirror."""

    ground_truth: np.ndarray
    stations: list[StationData]
    validation: list[StationData] = field(default_factory=list)
    model: str = "physical"
    initial: MirrorParams | None = None
    initial_axis: np.ndarray = field(default_factory=lambda: np.zeros(4))
    counts_per_rev: int = COUNTS_PER_REV


def decimate_station(st: StationData, params: MirrorParams, model: str, solver: SolverConfig,
                     rng: np.random.Generator) -> Observations:
    """Step 1: range filter, voxel grid on the projected points, cap; raw rows kept."""
    rows = np.flatnonzero(range_mask(st.raw, solver.min_range_m, solver.max_range_m))
    P = project(st.raw[rows], st.theta[rows], params.plane, params.axis_T, model)
    ok = np.all(np.isfinite(P), axis=1)
    rows, P = rows[ok], P[ok]
    rows = voxel_rows(P, solver.voxel_m, rows, rng)
    rows = subsample(rows, solver.max_points_per_station, rng)
    return Observations(st.raw[rows], st.theta[rows])


def _initial_params(problem: CalibrationProblem, gt: GroundTruth, solver: SolverConfig,
                    rng: np.random.Generator) -> tuple[MirrorParams, MirrorSearch | None]:
    """Step 0: the given initial mirror (tilt and azimuth refined by the NN score unless
    `solver.refine_initial` is off), or the nominal design with azimuth and tilt searched."""
    given = problem.initial
    if given is not None and not (solver.refine_initial and solver.tilt_search_deg > 0):
        return given, None
    samples = []
    for st in problem.stations:
        rows = np.flatnonzero(range_mask(st.raw, solver.min_range_m, solver.max_range_m))
        rows = subsample(rows, solver.search_points, rng)
        samples.append((st.raw[rows], st.theta[rows], st.pose))
    if given is None:
        az, tilt, dist, axis = None, solver.nominal_tilt_deg, solver.nominal_distance_m, problem.initial_axis
    else:
        (az, tilt, dist), axis = design_from_plane(given.plane), given.axis
    params, search = search_mirror(gt, samples, axis, problem.model, solver.azimuth_step_deg, tilt, dist,
                                   solver.tilt_search_deg, cap_m=max(solver.radius_m), azimuth_rad=az)
    return params, search


def _station_stats(outcome: OptimiseOutcome, i: int) -> tuple[float, int]:
    b = outcome.blocks[i]
    return math.sqrt(b.sq / max(b.n_res, 1)), b.n


def register_station(gt: GroundTruth, station: StationData, params: MirrorParams, model: str,
                     solver: SolverConfig, rng: np.random.Generator | None = None,
                     callback: Callable[[IterationRecord], None] | None = None) -> tuple[StationResult, list]:
    """Eq. 3: the pose of one station with the mirror calibration held fixed."""
    rng = rng if rng is not None else np.random.default_rng(solver.seed)
    obs = decimate_station(station, params, model, solver, rng)
    out = optimise(gt, [obs], params, [station.pose], model, solver, calib_free=False,
                   stage=f"validation:{station.name}", callback=callback)
    rms, n = _station_stats(out, 0)
    cov = out.normal_equations.covariance()
    return (StationResult(station.name, "validation", out.poses[0], rms, n, cov, out.converged,
                          out.iterations), out.history)


def calibrate_problem(problem: CalibrationProblem, solver: SolverConfig | None = None,
                      callback: Callable[[IterationRecord], None] | None = None,
                      ground_truth: GroundTruth | None = None) -> CalibrationResult:
    """Solve eq. 13 for mirror plane, axis and calibration-station poses; then eq. 3 for the rest."""
    solver = solver or SolverConfig()
    t0 = time.perf_counter()
    timings: dict[str, float] = {}

    def lap(name: str, start: float) -> float:
        now = time.perf_counter()
        timings[name] = now - start
        return now

    rng = np.random.default_rng(solver.seed)
    gt = ground_truth or GroundTruth.build(problem.ground_truth, solver.normal_knn)
    t = lap("ground_truth", t0)
    # 0. initialise
    params, search = _initial_params(problem, gt, solver, rng)
    t = lap("initialise", t)
    # 1. decimate (raw rows kept)
    observations = [decimate_station(st, params, problem.model, solver, rng) for st in problem.stations]
    t = lap("decimate", t)
    # 2–5. match, linearise, solve, update until converged
    out = optimise(gt, observations, params, [st.pose for st in problem.stations], problem.model,
                   solver, calib_free=True, callback=callback)
    t = lap("optimise", t)
    params = out.params
    cov_red = out.normal_equations.covariance()
    G = params.full_from_reduced()
    cov_full = G @ cov_red[:N_CALIB, :N_CALIB] @ G.T
    stations: dict[str, StationResult] = {}
    for i, st in enumerate(problem.stations):
        rms, n = _station_stats(out, i)
        sl = slice(N_CALIB + N_POSE * i, N_CALIB + N_POSE * (i + 1))
        stations[st.name] = StationResult(st.name, "calibration", out.poses[i], rms, n, cov_red[sl, sl],
                                          out.converged, out.iterations)
    ne = out.normal_equations
    history = list(out.history)
    # Validation stations: eq. 3, calibration fixed.
    for st in problem.validation:
        res, hist = register_station(gt, st, params, problem.model, solver, rng, callback)
        stations[st.name] = res
        history.extend(hist)
    lap("validation", t)
    log.info("calibration %s", ", ".join(f"{k} {v:.2f} s" for k, v in timings.items()))
    return CalibrationResult(
        model=problem.model, mirror_plane=params.plane, axis=params.axis,
        counts_per_rev=problem.counts_per_rev, stations=stations,
        rms_m=math.sqrt(ne.sq / max(ne.n_res, 1)), n_correspondences=int(ne.n),
        iterations=out.iterations, converged=out.converged, covariance=cov_full,
        residual=solver.residual, robust=solver.robust, history=history,
        initial_azimuth_rad=None if search is None else search.azimuth_rad,
        initial_tilt_deg=None if search is None else search.tilt_deg, seconds=time.perf_counter() - t0, timings=timings,
    )


def problem_from_config(config: CalibrationConfig) -> CalibrationProblem:
    """Load the ground truth and the station logs named by a config (through toolkit.io)."""
    from toolkit.io.clouds import read_cloud
    from toolkit.io.csvlog import read_log

    gt = np.asarray(read_cloud(config.ground_truth).xyz, dtype=float)
    if len(gt) < 10:
        raise InputError(f"{config.ground_truth}: ground truth has only {len(gt)} points")

    def station(s) -> StationData:
        cols = read_log(s.log)
        raw = np.column_stack([cols["x"], cols["y"], cols["z"]])
        if len(raw) == 0:
            raise InputError(f"{s.log}: log of station {s.name} has no points")
        return StationData(s.name, raw, cols["angle"], pose_from_tait_bryan(s.pose_tait_bryan))

    initial = None
    axis = np.zeros(4)
    if config.initial is not None:
        a = config.initial.axis
        axis = np.array([a.py, a.pz, a.fi, a.ka])
        if config.initial.mirror_plane is not None:
            initial = MirrorParams(config.initial.mirror_plane, axis)
    return CalibrationProblem(
        ground_truth=gt, stations=[station(s) for s in config.stations],
        validation=[station(s) for s in config.validation], model=config.model,
        initial=initial, initial_axis=axis, counts_per_rev=config.counts_per_rev,
    )


def calibrate(config: CalibrationConfig, callback: Callable[[IterationRecord], None] | None = None,
              model: str | None = None) -> CalibrationResult:
    """`mirrorlidar calibrate`'s engine: eq. 13 on the config's stations, eq. 3 on its validation.

    `model` overrides the config's mirror model (to fit both and compare them).
    """
    problem = problem_from_config(config)
    if model is not None:
        problem.model = model
    return calibrate_problem(problem, config.solver, callback)
