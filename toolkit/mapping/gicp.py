"""Generalized-ICP candidate factors (Open3D `registration_generalized_icp`), the fine alternative
to NDT for whole scans (issue 16: "NDT, or GICP if shown better on the same data").

NDT's 1–2 m voxels blur a single multi-beam scan's sparse rings; GICP matches each point's
local plane (covariance) instead, coarse to fine over `max_distance_m`. The result is an
`NdtMatch` (same judgement, information matrix and graph.json record as NDT), so the factor
graph does not care which matcher made a factor.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from toolkit.mapping.ndt import NdtMatch, NdtOptions, _angle_deg, _information


@dataclasses.dataclass(frozen=True)
class GicpOptions:
    """GICP candidate matching options."""

    downsample_m: float = 0.2
    max_distance_m: tuple[float, ...] = (1.5, 0.6, 0.25)
    max_iterations: int = 60
    min_fitness: float = 0.3
    max_correction_m: float = 2.0
    max_correction_deg: float = 10.0
    info_distance_m: float = 0.3
    info_points: int = 1500
    fitness_distance_m: float = 0.25  # the acceptance fitness's inlier distance, whatever the schedule's last one
    estimator: str = "generalized"  # or "point_to_plane" (the target's normals within normal_radius_m)
    normal_radius_m: float = 0.5

    def __post_init__(self) -> None:
        if self.estimator not in ESTIMATORS:
            raise ValueError(f"mapping.gicp.estimator: one of {', '.join(ESTIMATORS)}, got {self.estimator!r}")


#: `GicpOptions.estimator` values: Open3D's plane-to-plane GICP, or point-to-plane ICP
ESTIMATORS = ("generalized", "point_to_plane")


#: the neighbours of the normals (the plane of each point's covariance) that Open3D's GICP
#: estimates itself for a cloud without normals
GICP_NORMAL_NEIGHBOURS = 20


def with_gicp_normals(cloud):
    """`cloud`, given the normals Open3D's GICP would estimate for it (in place, once).

    Without normals, `registration_generalized_icp` estimates them for both clouds on every call:
    three times per pair with the coarse-to-fine schedule, and again in each pair a cloud takes
    part in (a third of an IMM pair's time). With them it builds the same covariances from them,
    so a cached cloud is given them once and every match gives the same result."""
    import open3d as o3d

    if not cloud.has_normals():
        cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(GICP_NORMAL_NEIGHBOURS))
    return cloud


def match_gicp(target, source, initial: np.ndarray, options: GicpOptions = GicpOptions(),
               i: int = -1, j: int = -1, kind: str = "consecutive") -> NdtMatch:
    """Register Open3D cloud `source` (node j) onto `target` (node i) from `initial` (i←j)."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    if options.estimator == "point_to_plane":
        target = o3d.geometry.PointCloud(target)  # a copy: the submap's cached cloud stays as it is
        target.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=options.normal_radius_m, max_nn=30))
        estimation = reg.TransformationEstimationPointToPlane()
        run = reg.registration_icp
    else:
        source, target = with_gicp_normals(source), with_gicp_normals(target)
        estimation = reg.TransformationEstimationForGeneralizedICP()
        run = reg.registration_generalized_icp
    T = np.asarray(initial, dtype=np.float64)
    res = None
    for dist in options.max_distance_m:
        res = run(source, target, float(dist), T, estimation,
                  reg.ICPConvergenceCriteria(max_iteration=options.max_iterations))
        T = np.asarray(res.transformation)
    corr = np.linalg.inv(initial) @ T
    bounded = bool(np.linalg.norm(corr[:3, 3]) <= options.max_correction_m
               and _angle_deg(corr) <= options.max_correction_deg)
    finite = bool(np.all(np.isfinite(T)))
    converged = bounded and finite
    if not finite:
        fitness = 0.0
    elif res is not None and options.max_distance_m[-1] == options.fitness_distance_m:
        fitness = float(res.fitness)  # Open3D's own, at the final pose and this distance: no second search
    else:
        fitness = float(reg.evaluate_registration(source, target, options.fitness_distance_m, T).fitness)
    accepted = converged and fitness >= options.min_fitness
    reason = "ok" if accepted else ("correction too large" if not converged
                                    else f"fitness {fitness:.3f} < {options.min_fitness}")
    info = np.zeros((6, 6))
    if accepted:
        info = _information(source, target, T, NdtOptions(info_distance_m=options.info_distance_m,
                                                          info_points=options.info_points))
        if not np.all(np.isfinite(info)) or np.linalg.matrix_rank(info) < 6:
            accepted, reason, info = False, "degenerate information", np.zeros((6, 6))
    return NdtMatch(i, j, kind, np.asarray(initial, dtype=np.float64), T, fitness,
                    float(res.inlier_rmse) if res is not None else float("nan"), converged, accepted, reason, info)
