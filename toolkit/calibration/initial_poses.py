"""Step 0 of eq. 13 for stations whose pose is rough or unknown (issue 17).

Ties `pose_search` to the problem: which stations need a search, what they are searched with,
and the search of validation stations once the calibration is known.

* the mirror azimuth, when no initial mirror gives it, from the stations' floors
  (`upright_search.floor_azimuth`: the azimuth that makes them thinnest); the joint search then
  only refines it (±1 grid step) instead of scanning the circle;
* calibration stations: a station without a pose gets one from the upright search
  (`upright_search.search_upright`: floor, then an FFT correlation over the footprint × headings,
  the best distinct peaks refined by ICP, an ambiguity error when a runner-up is as good), or,
  when no floor is found, from FPFH + RANSAC (Open3D) over a grid of mirror azimuths; then all
  stations go through the joint heading × azimuth search (`pose_search.joint_search`) with the
  nominal mirror (or the given one);
* validation stations: the same with the calibrated mirror held fixed (no azimuth unknown).

The searches run on the ground truth thinned to `SEARCH_VOXEL_M` (a KD-tree over a tenth of
the points answers the wide-radius queries of the coarse ICP several times faster).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from toolkit.calibration.config import SolverConfig
from toolkit.calibration.correspondences import GroundTruth, nn_distance
from toolkit.calibration.decimate import range_mask, voxel_rows
from toolkit.calibration.parameters import MirrorParams
from toolkit.calibration.pose_search import (
    FeatureTarget,
    InitialSearch,
    PoseSearch,
    StationSample,
    batch_icp,
    distinct_best,
    joint_search,
    merge_searches,
    rough_pose_global,
)
from toolkit.calibration.upright_search import (
    FLOOR_POINTS,
    MIN_FLOOR_SHARE,
    Floor,
    OccupancyField,
    UprightSearch,
    fit_floor,
    floor_azimuth,
    search_upright,
    structure_share,
)
from toolkit.geometry.mirror import nominal_mirror_plane
from toolkit.geometry.se3 import transform_points
from toolkit.geometry.tait_bryan import pose_from_tait_bryan

log = logging.getLogger(__name__)

SEARCH_VOXEL_M = 0.15
SAMPLE_ROWS = 20000  # raw rows per station kept for the searches (a random subset)
CHECK_RADIUS_M = 0.3  # a given pose is trusted when this share of points is within this radius ...
CHECK_SHARE = 0.8  # ... of the ground truth with the initial mirror
CHECK_POINTS = 3000
FLOOR_DECISIVE_SHARE = 0.2  # the floor gives the azimuth when its best joint share reaches this ...
FLOOR_DECISIVE_RATIO = 2.0  # ... and this many times the median share over the azimuth circle
FLOOR_GRID_DEG = 5.0  # the joint search tries the floor's azimuth and ± this
UPRIGHT_HEADING_RANGE_DEG = 15.0  # headings tried about an upright search's poses in the joint search
GLOBAL_CANDIDATES = 4  # distinct global-registration results carried into the joint search
POLISH_POINTS = 5000  # points and radii of the last refinement of a searched pose
POLISH_RADII_M = [0.3, 0.15, 0.1]


class SearchContext:
    """Ground truth prepared for the searches, each part built on first use: the tree of the
    thinned points (`gt`) and the FPFH features (`target`); `full` is the solver's ground truth."""

    def __init__(self, full: GroundTruth, solver: SolverConfig) -> None:
        self.full = full
        self.solver = solver

    @cached_property
    def gt(self) -> GroundTruth:
        rows = voxel_rows(self.full.points, SEARCH_VOXEL_M)
        return GroundTruth.build(self.full.points[rows], 12)

    @cached_property
    def field(self) -> OccupancyField:
        return OccupancyField.build(self.full.points)

    @cached_property
    def target(self) -> FeatureTarget:
        return FeatureTarget.build(self.full.points, self.solver.global_voxel_m)


def station_sample(name: str, raw: np.ndarray, theta: np.ndarray, pose: np.ndarray | None,
                   solver: SolverConfig, rng: np.random.Generator) -> StationSample:
    """A random subset of a station's rows within the solver's range limits."""
    rows = np.flatnonzero(range_mask(raw, solver.min_range_m, solver.max_range_m))
    rows = rng.permutation(rows)[:SAMPLE_ROWS]
    return StationSample(name, raw[rows], theta[rows], None if pose is None else np.asarray(pose, dtype=float))


def given_pose_share(gt: GroundTruth, sample: StationSample, params: MirrorParams, model: str) -> float:
    """Share of a station's sample points within `CHECK_RADIUS_M` of the ground truth at its given
    pose; of its points off the floor when it has one (a pose a metre off along the floor keeps
    its floor points near the ground truth: measured 0.79 of all points, 0.25 of those off the
    floor, at 1 m / 30° on the simulated garage, against 0.97 and 0.97 at 5 cm / 0.5°)."""
    L = params.project(sample.raw[:CHECK_POINTS], sample.theta[:CHECK_POINTS], model)
    floor = fit_floor(L)
    if floor.share >= MIN_FLOOR_SHARE:
        return float(structure_share(gt, sample.pose[None], L, floor, CHECK_RADIUS_M)[0])
    W = transform_points(sample.pose, L)
    W = W[np.all(np.isfinite(W), axis=1)]
    return float(np.mean(nn_distance(gt, W, CHECK_RADIUS_M) < CHECK_RADIUS_M)) if len(W) else 0.0


@dataclass
class FloorSearch:
    """The mirror azimuth from the stations' floors (`upright_search.floor_azimuth`): None when
    the floors are not decisive (then the pose search scans the azimuth circle)."""

    azimuth_rad: float | None
    floors: dict[str, Floor]
    info: dict  # for the JSON: grid, shares, per-station floor share and height


def nominal_cloud(model: str, tilt_deg: float, distance_m: float, axis: np.ndarray) -> Callable:
    """`cloud_at(azimuth_rad | None, raw, theta)`: raw rows projected with the nominal mirror."""
    def cloud_at(az: float | None, raw: np.ndarray, theta: np.ndarray) -> np.ndarray:
        return MirrorParams(nominal_mirror_plane(0.0 if az is None else az, tilt_deg, distance_m), axis).project(
            raw, theta, model)
    return cloud_at


def floor_search(samples: list[StationSample], cloud_at: Callable) -> FloorSearch:
    """The azimuth that makes the stations' floors thinnest, if it is decisive."""
    az_f, fl, f_grid, f_scores = floor_azimuth(
        [lambda a, st=st: cloud_at(a, st.raw[:FLOOR_POINTS], st.theta[:FLOOR_POINTS]) for st in samples])
    best_share = float(np.mean([f.share for f in fl]))
    decisive = best_share >= FLOOR_DECISIVE_SHARE and best_share >= FLOOR_DECISIVE_RATIO * float(np.median(f_scores))
    info = {"azimuth_deg": float(np.degrees(az_f)), "share": best_share, "used": bool(decisive),
            "azimuths_deg": f_grid.tolist(), "shares": f_scores.tolist(),
            "stations": {st.name: {"share": f.share, "height_m": f.height_m} for st, f in zip(samples, fl, strict=True)}}
    log.info("floor: azimuth %.1f°, mean floor share %.3f (median over the circle %.3f)%s", np.degrees(az_f),
             best_share, float(np.median(f_scores)), "" if decisive else ": not decisive, azimuth searched")
    return FloorSearch(az_f if decisive else None, {st.name: f for st, f in zip(samples, fl, strict=True)}, info)


def search_calibration_poses(ctx: SearchContext, samples: list[StationSample], model: str, tilt_deg: float,
                             distance_m: float, axis: np.ndarray, azimuth_rad: float | None,
                             floors: FloorSearch | None = None) -> InitialSearch:
    """Poses of all calibration stations and the mirror azimuth, searched jointly.

    `azimuth_rad` given (an initial mirror in the config): the azimuth is still refined
    about it; None: from the floors (`floors`, or searched here), else the full circle.
    """
    solver = ctx.solver
    cloud_at = nominal_cloud(model, tilt_deg, distance_m, axis)

    step = solver.azimuth_step_deg * 2.0
    grid = np.arange(0.0, 360.0, step)
    if floors is None and azimuth_rad is None:
        floors = floor_search(samples, cloud_at)
    if floors is not None and floors.azimuth_rad is not None:
        azimuth_rad = floors.azimuth_rad
    refine = (10.0, 5.0, 2.0)
    if floors is not None and floors.azimuth_rad is not None and azimuth_rad == floors.azimuth_rad:
        # the floor's azimuth is good to ~1° (measured 0.0–0.4° on the simulator): a narrow grid
        grid, refine = np.degrees(azimuth_rad) + np.array([-FLOOR_GRID_DEG, 0.0, FLOOR_GRID_DEG]), (2.0,)
    elif azimuth_rad is not None:
        grid = np.degrees(azimuth_rad) + np.arange(-2, 3) * step / 2.0
    globals_: dict[str, PoseSearch] = {}
    uprights: dict[str, UprightSearch] = {}
    known_az: float | None = azimuth_rad
    for st in samples:
        if st.pose is not None:
            continue
        if known_az is not None:  # upright search: floor, FFT correlation, ICP of the best peaks
            floor = floors.floors[st.name] if floors is not None and floors.azimuth_rad == known_az else \
                fit_floor(cloud_at(known_az, st.raw[:FLOOR_POINTS], st.theta[:FLOOR_POINTS]))
            if floor.share >= MIN_FLOOR_SHARE:
                up = search_upright(ctx.gt, ctx.field, st.name,
                                    lambda rows, st=st, az=known_az: cloud_at(az, st.raw[rows], st.theta[rows]),
                                    st.raw, st.theta, floor, solver.search_radius_m[1:])
                st.pose, st.alternatives = up.pose, up.alternatives
                uprights[st.name] = up
                continue
        # no floor to go by: FPFH + RANSAC. The first station without a pose scans the azimuth
        # grid (one RANSAC each); the others register at the azimuth found, with `global_trials` seeds
        radii = solver.search_radius_m[:-1]
        if known_az is None:  # one RANSAC per azimuth, then more seeds at the three best azimuths
            search, az = rough_pose_global(ctx.gt, ctx.target, st, cloud_at, list(np.radians(grid)), radii,
                                           seed=solver.seed)
            best_az = [np.radians(grid[i]) for i in np.argsort(-search.scores)[:3]]
            more, az2 = rough_pose_global(ctx.gt, ctx.target, st, cloud_at, best_az, radii, seed=solver.seed + 1,
                                          trials=max(1, solver.global_trials - 1))
            search = merge_searches(search, more)
            az = az if search.best < len(grid) else az2
        else:
            search, az = rough_pose_global(ctx.gt, ctx.target, st, cloud_at, [known_az], radii,
                                           seed=solver.seed, trials=solver.global_trials)
        _adopt_global(st, search)
        known_az = az if known_az is None else known_az
        globals_[st.name] = search
        log.info("station %s: global registration, best inlier share %.3f (margin %.3f)", st.name,
                 search.scores[search.best], search.margin)
    heading_range = solver.heading_range_deg if not (globals_ or uprights) else min(solver.heading_range_deg, 45.0)
    if len(uprights) == len(samples):  # every heading from the upright search (3° grid, then ICP)
        heading_range = min(heading_range, UPRIGHT_HEADING_RANGE_DEG)
    out = joint_search(ctx.gt, samples, cloud_at, grid, solver.heading_step_deg, heading_range,
                       solver.search_radius_m, refine)
    polish(ctx, out, samples, cloud_at)
    for name, g in globals_.items():
        out.stations[name].global_search = g.as_dict()
    for name, u in uprights.items():
        out.stations[name].global_search = u.as_dict()
    out.floor = None if floors is None else floors.info
    return out


def _adopt_global(sample: StationSample, search: PoseSearch) -> None:
    """A station registered globally starts from the best result; a garage of pillars repeats
    itself, so the runners-up that ended elsewhere stay candidates of the joint search."""
    sample.pose = search.pose
    T_final = np.array([pose_from_tait_bryan(v) for v in search.final])
    sample.alternatives = [T_final[i] for i in distinct_best(T_final, search.scores, GLOBAL_CANDIDATES)[1:]]


def polish(ctx: SearchContext, out: InitialSearch, samples: list[StationSample], cloud_at) -> None:
    """Each chosen pose refined once more on more points and tighter radii (the joint search
    stops at 0.3 m with a few hundred points, ~4 cm / 1° off; the solver's basin is tighter)."""
    for st in samples:
        Q = cloud_at(out.azimuth_rad, st.raw[:POLISH_POINTS], st.theta[:POLISH_POINTS])
        T, _ = batch_icp(ctx.gt, Q, out.poses[st.name][None], POLISH_RADII_M, iterations=8)
        out.poses[st.name] = T[0]
        out.stations[st.name].pose = T[0]


def search_validation_pose(ctx: SearchContext, sample: StationSample, params: MirrorParams,
                           model: str) -> InitialSearch:
    """Pose of a validation station with the calibration fixed (eq. 3's starting point)."""
    solver = ctx.solver

    def cloud_at(_az: float | None, raw: np.ndarray, theta: np.ndarray) -> np.ndarray:
        return params.project(raw, theta, model)

    g: dict | None = None
    if sample.pose is None:
        floor = fit_floor(params.project(sample.raw[:FLOOR_POINTS], sample.theta[:FLOOR_POINTS], model))
        if floor.share >= MIN_FLOOR_SHARE:
            up = search_upright(ctx.gt, ctx.field, sample.name,
                                lambda rows: params.project(sample.raw[rows], sample.theta[rows], model),
                                sample.raw, sample.theta, floor, solver.search_radius_m[1:])
            sample.pose, sample.alternatives = up.pose, up.alternatives
            g = up.as_dict()
        else:
            srch, _ = rough_pose_global(ctx.gt, ctx.target, sample, cloud_at, [None], solver.search_radius_m[:-1],
                                        seed=solver.seed, trials=solver.global_trials)
            _adopt_global(sample, srch)
            g = srch.as_dict()
    out = joint_search(ctx.gt, [sample], cloud_at, None, solver.heading_step_deg,
                       solver.heading_range_deg if g is None else 45.0, solver.search_radius_m)
    polish(ctx, out, [sample], cloud_at)
    if g is not None:
        out.stations[sample.name].global_search = g
    return out
