"""Step 0 of eq. 13 for stations whose pose is rough or unknown (issue 17).

Ties `pose_search` to the problem: which stations need a search, what they are searched with,
and the search of validation stations once the calibration is known.

* calibration stations: a station without a pose gets one from FPFH + RANSAC (Open3D) over a
  grid of mirror azimuths (the first such station) or at the azimuth found so far (the others);
  then all stations go through the joint heading × azimuth search (`pose_search.joint_search`)
  with the nominal mirror (or the given one);
* validation stations: the same with the calibrated mirror held fixed (no azimuth unknown).

The searches run on the ground truth thinned to `SEARCH_VOXEL_M` (a KD-tree over a tenth of
the points answers the wide-radius queries of the coarse ICP several times faster).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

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
    joint_search,
    rough_pose_global,
)
from toolkit.geometry.mirror import nominal_mirror_plane
from toolkit.geometry.se3 import transform_points

log = logging.getLogger(__name__)

SEARCH_VOXEL_M = 0.15
SAMPLE_ROWS = 20000  # raw rows per station kept for the searches (a random subset)
CHECK_RADIUS_M = 0.3  # a given pose is trusted when this share of points is within this radius ...
CHECK_SHARE = 0.8  # ... of the ground truth with the initial mirror


@dataclass
class SearchContext:
    """Ground truth prepared for the searches (thinned tree; FPFH features on demand)."""

    gt: GroundTruth
    points: np.ndarray
    solver: SolverConfig
    _target: FeatureTarget | None = None

    @classmethod
    def build(cls, gt: GroundTruth, solver: SolverConfig) -> SearchContext:
        rows = voxel_rows(gt.points, SEARCH_VOXEL_M)
        return cls(GroundTruth.build(gt.points[rows], 12), gt.points, solver)

    @property
    def target(self) -> FeatureTarget:
        if self._target is None:
            self._target = FeatureTarget.build(self.points, self.solver.global_voxel_m)
        return self._target


def station_sample(name: str, raw: np.ndarray, theta: np.ndarray, pose: np.ndarray | None,
                   solver: SolverConfig, rng: np.random.Generator) -> StationSample:
    """A random subset of a station's rows within the solver's range limits."""
    rows = np.flatnonzero(range_mask(raw, solver.min_range_m, solver.max_range_m))
    rows = rng.permutation(rows)[:SAMPLE_ROWS]
    return StationSample(name, raw[rows], theta[rows], None if pose is None else np.asarray(pose, dtype=float))


def given_pose_share(gt: GroundTruth, sample: StationSample, params: MirrorParams, model: str) -> float:
    """Share of a station's sample points within `CHECK_RADIUS_M` of the ground truth at its given pose."""
    W = transform_points(sample.pose, params.project(sample.raw[:2000], sample.theta[:2000], model))
    W = W[np.all(np.isfinite(W), axis=1)]
    return float(np.mean(nn_distance(gt, W, CHECK_RADIUS_M) < CHECK_RADIUS_M)) if len(W) else 0.0


def search_radii(solver: SolverConfig) -> list[float]:
    return list(solver.search_radius_m)


def search_calibration_poses(ctx: SearchContext, samples: list[StationSample], model: str, tilt_deg: float,
                             distance_m: float, axis: np.ndarray, azimuth_rad: float | None) -> InitialSearch:
    """Poses of all calibration stations and the mirror azimuth, searched jointly.

    `azimuth_rad` given (an initial mirror in the config): the azimuth is still refined
    about it; None: the full circle is searched.
    """
    solver = ctx.solver

    def cloud_at(az: float | None, raw: np.ndarray, theta: np.ndarray) -> np.ndarray:
        return MirrorParams(nominal_mirror_plane(0.0 if az is None else az, tilt_deg, distance_m), axis).project(
            raw, theta, model)

    step = solver.azimuth_step_deg * 2.0
    grid = np.arange(0.0, 360.0, step)
    if azimuth_rad is not None:
        grid = np.degrees(azimuth_rad) + np.arange(-2, 3) * step / 2.0
    globals_: dict[str, PoseSearch] = {}
    known_az: float | None = azimuth_rad
    for st in samples:
        if st.pose is not None:
            continue
        cands = list(np.radians(grid)) if known_az is None else [known_az - np.radians(step), known_az,
                                                                 known_az + np.radians(step)]
        search, az = rough_pose_global(ctx.gt, ctx.target, st, cloud_at, cands, search_radii(solver)[:-1],
                                       seed=solver.seed)
        st.pose = search.pose
        known_az = az if known_az is None else known_az
        globals_[st.name] = search
        log.info("station %s: global registration, best inlier share %.3f (margin %.3f)", st.name,
                 search.scores[search.best], search.margin)
    heading_range = solver.heading_range_deg if not globals_ else min(solver.heading_range_deg, 45.0)
    out = joint_search(ctx.gt, samples, cloud_at, grid, solver.heading_step_deg, heading_range,
                       search_radii(solver))
    for name, g in globals_.items():
        out.stations[name].global_search = g.as_dict()
    return out


def search_validation_pose(ctx: SearchContext, sample: StationSample, params: MirrorParams,
                           model: str) -> InitialSearch:
    """Pose of a validation station with the calibration fixed (eq. 3's starting point)."""
    solver = ctx.solver

    def cloud_at(_az: float | None, raw: np.ndarray, theta: np.ndarray) -> np.ndarray:
        return params.project(raw, theta, model)

    g = None
    if sample.pose is None:
        g, _ = rough_pose_global(ctx.gt, ctx.target, sample, cloud_at, [None], search_radii(solver)[:-1],
                                 seed=solver.seed)
        sample.pose = g.pose
    out = joint_search(ctx.gt, [sample], cloud_at, None, solver.heading_step_deg,
                       solver.heading_range_deg if g is None else 45.0, search_radii(solver))
    if g is not None:
        out.stations[sample.name].global_search = g.as_dict()
    return out
