"""Multi-view mirror calibration (eq. 13) and validation registration (eq. 3).

`calibrate_problem` reads like eq. 13:

0. check + initialise — observability of the data (points, angle coverage, encoder, ground
   truth planes); without an initial mirror, the normal's azimuth from the stations' floors
   (thinnest floor, no pose needed); station poses searched when rough (heading × azimuth) or
   absent (upright search: FFT correlation over the footprint × headings, FPFH + RANSAC when
   there is no floor); config values, or the nominal mirror with its azimuth and tilt refined;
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
from toolkit.calibration.correspondences import GroundTruth, nn_distance
from toolkit.calibration.decimate import range_mask, subsample, voxel_rows
from toolkit.calibration.harmonics_effect import harmonics_effect
from toolkit.calibration.initial_poses import (
    CHECK_SHARE,
    SearchContext,
    floor_search,
    given_pose_share,
    nominal_cloud,
    search_calibration_poses,
    search_validation_pose,
    station_sample,
)
from toolkit.calibration.initialise import MirrorSearch, design_from_plane, search_mirror
from toolkit.calibration.observability import (
    Observability,
    check_ground_truth,
    check_inliers,
    check_normal_equations,
    check_station,
)
from toolkit.calibration.optimise import ConvergenceError, Observations, OptimiseOutcome, optimise
from toolkit.calibration.parameters import N_POSE, MirrorParams
from toolkit.calibration.pose_search import InitialSearch
from toolkit.calibration.result import CalibrationResult, IterationRecord, StationResult
from toolkit.constants import COUNTS_PER_REV
from toolkit.errors import InputError
from toolkit.geometry.mirror import nominal_mirror_plane
from toolkit.geometry.se3 import transform_points
from toolkit.geometry.tait_bryan import pose_from_tait_bryan

log = logging.getLogger(__name__)

DEFAULT_HARMONICS = 2  # encoder harmonics estimated by default (first: off-centre ring, second: ellipse)
HARMONICS_MIN_COVERAGE = 0.9  # ... when every calibration station fills this share of the angle circle
HARMONICS_MIN_POINTS = 25000  # ... and keeps this many decimated points (see `_harmonics_allowed`)
POSE_NAMES = ("vx", "vy", "vz", "wx", "wy", "wz")
SEARCH_SEED_OFFSET = 17  # the pose searches' random stream is solver.seed + this


@dataclass
class StationData:
    """A static station: raw Livox points (N,3), encoder angles (N,), initial pose (4,4) — rough,
    or None (searched) — and optionally the point times (N,) for the encoder checks."""

    name: str
    raw: np.ndarray
    theta: np.ndarray
    pose: np.ndarray | None
    t: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.raw = np.asarray(self.raw, dtype=float).reshape(-1, 3)
        self.theta = np.asarray(self.theta, dtype=float).reshape(-1)
        if self.pose is not None:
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
    encoder_harmonics: int | None = None  # K; None: 2 when the data allow (issue 17)


def decimate_station(st: StationData, params: MirrorParams, model: str, solver: SolverConfig,
                     rng: np.random.Generator) -> Observations:
    """Step 1: range filter, voxel grid on the projected points, cap; raw rows kept."""
    rows = np.flatnonzero(range_mask(st.raw, solver.min_range_m, solver.max_range_m))
    P = params.project(st.raw[rows], st.theta[rows], model)
    ok = np.all(np.isfinite(P), axis=1)
    rows, P = rows[ok], P[ok]
    rows = voxel_rows(P, solver.voxel_m, rows, rng)
    rows = subsample(rows, solver.max_points_per_station, rng)
    return Observations(st.raw[rows], st.theta[rows])


def _design(problem: CalibrationProblem, solver: SolverConfig) -> tuple[float | None, float, float, np.ndarray]:
    """(normal azimuth or None, tilt °, distance m, axis) of the given initial mirror, else of the
    nominal design with the azimuth unknown."""
    if problem.initial is None:
        return None, solver.nominal_tilt_deg, solver.nominal_distance_m, problem.initial_axis
    (az, tilt, dist), axis = design_from_plane(problem.initial.plane), problem.initial.axis
    return az, tilt, dist, axis


def _initial_params(problem: CalibrationProblem, poses: list[np.ndarray], gt: GroundTruth, solver: SolverConfig,
                    rng: np.random.Generator, azimuth_rad: float | None = None) -> tuple[MirrorParams, MirrorSearch | None]:
    """Step 0: the given initial mirror (tilt and azimuth refined by the NN score unless
    `solver.refine_initial` is off), or the nominal design with azimuth and tilt searched
    (only refined about `azimuth_rad` when the joint pose search found it)."""
    if problem.initial is not None and not (solver.refine_initial and solver.tilt_search_deg > 0):
        return problem.initial, None
    samples = []
    for st, pose in zip(problem.stations, poses, strict=True):
        rows = np.flatnonzero(range_mask(st.raw, solver.min_range_m, solver.max_range_m))
        rows = subsample(rows, solver.search_points, rng)
        samples.append((st.raw[rows], st.theta[rows], pose))
    az, tilt, dist, axis = _design(problem, solver)
    az = az if azimuth_rad is None else azimuth_rad
    params, search = search_mirror(gt, samples, axis, problem.model, solver.azimuth_step_deg, tilt, dist,
                                   solver.tilt_search_deg, cap_m=max(solver.radius_m), azimuth_rad=az)
    return params, search


def _station_stats(outcome: OptimiseOutcome, i: int) -> tuple[float, int]:
    b = outcome.blocks[i]
    return math.sqrt(b.sq / max(b.n_res, 1)), b.n


def register_station(gt: GroundTruth, station: StationData, params: MirrorParams, model: str,
                     solver: SolverConfig, rng: np.random.Generator | None = None,
                     callback: Callable[[IterationRecord], None] | None = None,
                     pose: np.ndarray | None = None) -> tuple[StationResult, list]:
    """Eq. 3: the pose of one station with the mirror calibration held fixed (from `pose`, or
    the station's own initial pose)."""
    rng = rng if rng is not None else np.random.default_rng(solver.seed)
    start = station.pose if pose is None else pose
    if start is None:
        raise ValueError(f"station {station.name}: no initial pose to register from")
    obs = decimate_station(station, params, model, solver, rng)
    out = optimise(gt, [obs], params, [start], model, solver, calib_free=False,
                   stage=f"validation:{station.name}", callback=callback)
    rms, n = _station_stats(out, 0)
    cov = out.normal_equations.covariance()
    res = StationResult(station.name, "validation", out.poses[0], rms, n, cov, out.converged, out.iterations)
    res.inlier_share = inlier_share(gt, obs, params, out.poses[0], model, solver.radius_m[-1])
    return res, out.history


def inlier_share(gt: GroundTruth, obs: Observations, params: MirrorParams, pose: np.ndarray, model: str,
                 radius_m: float) -> float:
    """Share of a station's decimated points within `radius_m` of the ground truth."""
    W = transform_points(pose, params.project(obs.raw, obs.theta, model))
    ok = np.all(np.isfinite(W), axis=1)
    if not ok.any():
        return 0.0
    return float(np.mean(nn_distance(gt, W[ok], radius_m) < radius_m) * ok.mean())


def _pre_checks(problem: CalibrationProblem, gt: GroundTruth, solver: SolverConfig, report: Observability) -> int:
    """Observability before solving; returns the number of encoder harmonics to estimate."""
    K = problem.encoder_harmonics
    for st in problem.stations + problem.validation:
        usable = range_mask(st.raw, solver.min_range_m, solver.max_range_m)
        check_station(st.name, st.raw, st.theta, usable, st.t, solver.min_points, solver.min_angle_coverage,
                      report, K or 0)
    check_ground_truth(gt, report, np.random.default_rng(solver.seed + SEARCH_SEED_OFFSET))
    covers = [report.stations[st.name]["angle_coverage"] for st in problem.stations]
    if K is None:  # default: two harmonics when every calibration station fills the circle
        K = DEFAULT_HARMONICS if min(covers) >= HARMONICS_MIN_COVERAGE else 0
        if K == 0:
            report.warn(f"encoder harmonics off: a calibration station covers only {min(covers):.0%} of the "
                        f"mirror angle (at least {HARMONICS_MIN_COVERAGE:.0%} needed)")
    return int(K)


def _harmonics_allowed(K: int, auto: bool, observations: list[Observations], report: Observability) -> int:
    """The default K is dropped to 0 when a station keeps fewer than `HARMONICS_MIN_POINTS`
    decimated points: measured on the simulator (2 stations, 2 cm noise), ~16 000 points per
    station (voxel 0.1 m) estimate harmonics 0.008° off on data without any — worse than not
    estimating them — while ~30 000 (voxel 0.05 m) get within 0.001°."""
    n_min = min(len(o.raw) for o in observations)
    if auto and K and n_min < HARMONICS_MIN_POINTS:
        report.warn(f"encoder harmonics off: a calibration station keeps only {n_min} points after decimation "
                    f"(at least {HARMONICS_MIN_POINTS} needed; lower solver.voxel_m, e.g. 0.05, or set "
                    "encoder_harmonics explicitly)")
        K = 0
    report.ground_truth["encoder_harmonics"] = int(K)
    return K


def _search_poses(problem: CalibrationProblem, ctx: SearchContext, solver: SolverConfig,
                  rng: np.random.Generator, force: bool = False
                  ) -> tuple[list[np.ndarray], InitialSearch | None, tuple | None]:
    """Initial calibration-station poses: as given, or searched (heading × azimuth, FPFH + RANSAC)
    when a pose is missing, when `pose_search` asks for it, or (auto) when a given pose fails
    the quick check against the ground truth with the nominal (or given) mirror, or (`force`)
    when solving from the given poses ended in a wrong basin. The third
    value is the initial mirror found for that check (reused), or None."""
    missing = [st.name for st in problem.stations if st.pose is None]
    if solver.pose_search == "off":
        if missing:
            raise InputError(f"station {missing[0]}: no pose_tait_bryan and solver.pose_search is off")
        return [st.pose for st in problem.stations], None, None
    az, tilt, dist, axis = _design(problem, solver)
    # the searches draw from their own stream, so a run with good poses decimates exactly as before
    search_rng = np.random.default_rng(solver.seed + SEARCH_SEED_OFFSET)
    samples = [station_sample(st.name, st.raw, st.theta, st.pose, solver, search_rng) for st in problem.stations]
    # no initial mirror: its azimuth from the stations' floors first (no pose needed), for the check and the search
    floors = floor_search(samples, nominal_cloud(problem.model, tilt, dist, axis)) if az is None else None
    if solver.pose_search == "auto" and not missing and not force:
        given = [st.pose for st in problem.stations]
        if floors is not None and floors.azimuth_rad is not None:
            # the quick check with the nominal mirror at the floor's azimuth: a pose a metre off is
            # told apart without the mirror search first; when it passes, the mirror is searched
            # from the given poses as before (the same initial mirror, so the same decimation)
            quick = MirrorParams(nominal_mirror_plane(floors.azimuth_rad, tilt, dist), axis)
            shares = [given_pose_share(ctx.full, smp, quick, problem.model) for smp in samples]
            if min(shares) >= CHECK_SHARE:
                return given, None, _initial_params(problem, given, ctx.full, solver, rng)
        else:
            found = _initial_params(problem, given, ctx.full, solver, rng)
            shares = [given_pose_share(ctx.full, smp, found[0], problem.model) for smp in samples]
            if min(shares) >= CHECK_SHARE:
                return given, None, found
        log.info("given poses fail the check (inlier shares %s): searching", ", ".join(f"{v:.2f}" for v in shares))
    search = search_calibration_poses(ctx, samples, problem.model, tilt, dist, axis, az, floors)
    return [search.poses[st.name] for st in problem.stations], search, None


def calibrate_problem(problem: CalibrationProblem, solver: SolverConfig | None = None,
                      callback: Callable[[IterationRecord], None] | None = None,
                      ground_truth: GroundTruth | None = None) -> CalibrationResult:
    """Solve eq. 13 for mirror plane, axis (, encoder harmonics) and calibration-station poses;
    then eq. 3 for the rest. Undetermined data raise InputError; a wrong basin WrongBasinError."""
    solver = solver or SolverConfig()
    t0 = time.perf_counter()
    timings: dict[str, float] = {}

    def lap(name: str, start: float) -> float:
        now = time.perf_counter()
        timings[name] = now - start
        return now

    rng = np.random.default_rng(solver.seed)
    report = Observability()
    gt = ground_truth or GroundTruth.build(problem.ground_truth, solver.normal_knn)
    t = lap("ground_truth", t0)
    K = _pre_checks(problem, gt, solver, report)
    t = lap("checks", t)
    # 0. initialise: station poses (searched when rough or absent), then the mirror
    ctx = SearchContext(gt, solver)  # thinned tree and features built only if a search runs
    K0, checked = K, list(report.warnings)  # the warnings of the checks before any attempt
    for attempt in range(2):  # auto: given poses first; a wrong basin from them triggers the search
        poses, pose_search, found = _search_poses(problem, ctx, solver, rng, force=attempt == 1)
        t = lap("pose_search", t)
        params, search = found or _initial_params(problem, poses, gt, solver, rng,
                                                  None if pose_search is None else pose_search.azimuth_rad)
        t = lap("initialise", t)
        # 1. decimate (raw rows kept)
        observations = [decimate_station(st, params, problem.model, solver, rng) for st in problem.stations]
        K = _harmonics_allowed(K0, problem.encoder_harmonics is None, observations, report)
        params = MirrorParams(params.plane, params.axis, np.zeros(2 * K))
        t = lap("decimate", t)
        try:
            # 2–5. match, linearise, solve, update until converged
            out = optimise(gt, observations, params, poses, problem.model, solver, calib_free=True,
                           callback=callback)
            t = lap("optimise", t)
            params = out.params
            ne = out.normal_equations
            nc = params.n_reduced
            # checks after solving: conditioning, then the wrong-basin test per station
            check_normal_equations(ne.H.toarray(), nc, list(params.reduced_names())
                                   + [f"{st.name}.{c}" for st in problem.stations for c in POSE_NAMES],
                                   report, solver.max_condition, solver.warn_condition)
            cov_red = ne.covariance()
            G = params.full_from_reduced()
            cov_full = G @ cov_red[:nc, :nc] @ G.T
            stations: dict[str, StationResult] = {}
            for i, st in enumerate(problem.stations):
                rms, n = _station_stats(out, i)
                sl = slice(nc + N_POSE * i, nc + N_POSE * (i + 1))
                res = StationResult(st.name, "calibration", out.poses[i], rms, n, cov_red[sl, sl], out.converged,
                                    out.iterations)
                res.inlier_share = inlier_share(gt, observations[i], params, out.poses[i], problem.model,
                                                solver.radius_m[-1])
                check_inliers(st.name, res.inlier_share, solver.radius_m[-1], report, solver.min_inlier_share,
                              solver.warn_inlier_share)
                stations[st.name] = res
            break
        except ConvergenceError as exc:
            if attempt or pose_search is not None or solver.pose_search != "auto":
                raise
            log.info("the given poses led nowhere (%s): searching them", exc)
            report.warnings = list(checked)  # the abandoned attempt's warnings (inliers, conditioning, K) go
    history = list(out.history)
    effect = harmonics_effect(gt, observations, params, out.poses, problem.model, solver.radius_m[-1],
                              solver.max_variation if solver.residual == "point_to_plane" else None)
    if effect is not None:
        log.info("encoder harmonics: residual RMS %.2f mm with them, %.2f mm without (same mirror and poses); "
                 "they move the points %.2f mm RMS", 1e3 * effect["rms_with_m"], 1e3 * effect["rms_without_m"],
                 1e3 * effect["moved_rms_m"])
    # Validation stations: eq. 3, calibration fixed; rough or missing poses searched first.
    searches = {} if pose_search is None else {"calibration": pose_search}
    for st in problem.validation:
        start = st.pose
        if solver.pose_search != "off":
            smp = station_sample(st.name, st.raw, st.theta, st.pose, solver,
                                 np.random.default_rng(solver.seed + SEARCH_SEED_OFFSET))
            if st.pose is None or solver.pose_search in ("heading", "global") or \
                    given_pose_share(gt, smp, params, problem.model) < CHECK_SHARE:
                vs = search_validation_pose(ctx, smp, params, problem.model)
                searches[st.name] = vs
                start = vs.poses[st.name]
        elif start is None:
            raise InputError(f"station {st.name}: no pose_tait_bryan and solver.pose_search is off")
        res, hist = register_station(gt, st, params, problem.model, solver, rng, callback, pose=start)
        check_inliers(st.name, res.inlier_share, solver.radius_m[-1], report, solver.min_inlier_share,
                      solver.warn_inlier_share)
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
        encoder_harmonics=params.harmonics, covariance_parameters=list(params.names()),
        observability=report, pose_searches=searches, harmonics_effect=effect,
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
        pose = None if s.pose_tait_bryan is None else pose_from_tait_bryan(s.pose_tait_bryan)
        return StationData(s.name, raw, cols["angle"], pose, cols.get("t"))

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
        encoder_harmonics=config.encoder_harmonics,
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
