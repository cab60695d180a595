"""NDT matching of two submaps with Open3D's `registration_ndt` (paper §5, Fig. 13).

A candidate factor between submaps i (target) and j (source) is the relative pose i←j found by
the normal distributions transform, coarse to fine over the voxel sizes in `NdtOptions.voxel_m`.
Open3D's result carries no convergence flag, so convergence here means: the finest level moved
the estimate less than `converge_m` / `converge_deg` from the level before it, and the total
correction from the initial guess stays within `max_correction_m` / `max_correction_deg`. The
candidate is accepted when it converged and its fitness (share of source points with an NDT
inlier) is at least `min_fitness` (the failed ones become Fig. 13's missing edge).

The information matrix comes from the fit: Open3D's point-to-point information matrix over the
correspondences within `info_distance_m` at the solution, divided by their mean squared
distance, scaled down to `info_points` independent points (neighbouring residuals are
correlated), and moved from Open3D's left (target-frame) perturbation to GTSAM's right
(source-frame) perturbation with the adjoint. Order (rx, ry, rz, tx, ty, tz), as in GTSAM.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial.transform import Rotation


@dataclasses.dataclass(frozen=True)
class NdtOptions:
    """NDT candidate matching options."""

    target_downsample_m: float = 0.2
    source_downsample_m: float = 0.5
    voxel_m: tuple[float, ...] = (2.0, 1.0)
    max_iterations: int = 40
    min_points_per_voxel: int = 6
    min_fitness: float = 0.5
    converge_m: float = 0.05
    converge_deg: float = 0.5
    max_correction_m: float = 2.0
    max_correction_deg: float = 10.0
    info_distance_m: float = 0.5
    info_points: int = 1500


@dataclasses.dataclass
class NdtMatch:
    """One candidate factor between submaps `i` (target) and `j` (source)."""

    i: int
    j: int
    kind: str
    initial: np.ndarray
    transformation: np.ndarray
    fitness: float
    inlier_rmse: float
    converged: bool
    accepted: bool
    reason: str
    information: np.ndarray

    def summary(self) -> dict:
        """JSON-friendly scores (graph.json)."""
        corr = np.linalg.inv(self.initial) @ self.transformation
        return {"i": self.i, "j": self.j, "kind": self.kind, "accepted": self.accepted, "reason": self.reason,
                "converged": self.converged, "fitness": round(float(self.fitness), 6),
                "inlier_rmse": round(float(self.inlier_rmse), 6),
                "correction_m": round(float(np.linalg.norm(corr[:3, 3])), 6),
                "correction_deg": round(float(np.degrees(np.linalg.norm(
                    Rotation.from_matrix(corr[:3, :3]).as_rotvec()))), 6),
                "transformation": np.round(self.transformation, 9).tolist()}


def _angle_deg(T: np.ndarray) -> float:
    return float(np.degrees(np.linalg.norm(Rotation.from_matrix(T[:3, :3]).as_rotvec())))


def adjoint(T: np.ndarray) -> np.ndarray:
    """GTSAM-ordered (rotation, translation) adjoint of a pose: ξ_left = Ad_T · ξ_right."""
    R, t = T[:3, :3], T[:3, 3]
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    ad = np.zeros((6, 6))
    ad[:3, :3] = R
    ad[3:, 3:] = R
    ad[3:, :3] = tx @ R
    return ad


def match_ndt(target, source, initial: np.ndarray, options: NdtOptions = NdtOptions(),
              i: int = -1, j: int = -1, kind: str = "consecutive") -> NdtMatch:
    """Register Open3D cloud `source` (submap j) onto `target` (submap i) from `initial` (i←j)."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    T = np.asarray(initial, dtype=np.float64)
    previous = T
    res = None
    for voxel in options.voxel_m:
        opt = reg.NormalDistributionsTransformOption(voxel_size=float(voxel),
                                                      min_points_per_voxel=options.min_points_per_voxel,
                                                      max_iteration=options.max_iterations)
        res = reg.registration_ndt(source, target, opt, T)
        previous, T = T, np.asarray(res.transformation)
    step = np.linalg.inv(previous) @ T
    corr = np.linalg.inv(initial) @ T
    fine_ok = (np.linalg.norm(step[:3, 3]) < options.converge_m and _angle_deg(step) < options.converge_deg)
    if len(options.voxel_m) < 2:
        fine_ok = True
    bounded = (np.linalg.norm(corr[:3, 3]) <= options.max_correction_m
               and _angle_deg(corr) <= options.max_correction_deg)
    converged = bool(fine_ok and bounded and np.all(np.isfinite(T)))
    fitness = float(res.fitness) if res is not None else 0.0
    accepted = converged and fitness >= options.min_fitness
    if accepted:
        reason = "ok"
    elif not converged:
        reason = "not converged" if bounded else "correction too large"
    else:
        reason = f"fitness {fitness:.3f} < {options.min_fitness}"
    info = np.zeros((6, 6))
    if accepted:
        info = _information(source, target, T, options)
        if not np.all(np.isfinite(info)) or np.linalg.matrix_rank(info) < 6:
            accepted, reason, info = False, "degenerate information", np.zeros((6, 6))
    return NdtMatch(i, j, kind, np.asarray(initial, dtype=np.float64), T, fitness,
                    float(res.inlier_rmse) if res is not None else float("nan"), converged, accepted, reason, info)


def _information(source, target, T: np.ndarray, options: NdtOptions) -> np.ndarray:
    import open3d as o3d

    reg = o3d.pipelines.registration
    ev = reg.evaluate_registration(source, target, options.info_distance_m, T)
    n = max(len(ev.correspondence_set), 1)
    sigma2 = max(float(ev.inlier_rmse) ** 2, 1e-6)
    g = np.asarray(reg.get_information_matrix_from_point_clouds(source, target, options.info_distance_m, T))
    info_left = g / sigma2 * min(1.0, options.info_points / n)
    ad = adjoint(T)
    return ad.T @ info_left @ ad
