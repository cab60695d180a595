"""Mapping a sequence of whole scans (a scan folder, KITTI-style sequence or bag): checked
odometry → one node per scan → GICP/NDT between consecutive scans and loop closures by
proximity → factor graph (paper §5, Fig. 13, on any input; issue 16).

Rough prior poses per scan (`priors`, e.g. `--initial-poses`) are the odometry's motion model
and the graph's odometry factors (with `MappingOptions.graph` sigmas); without them the checked
odometry's own poses are. Frames the odometry could not register get no node: their pose in the
output trajectory is the odometry's prediction, marked failed in the health records.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable, Sequence

import numpy as np

from toolkit.geometry.trajectory import Trajectory
from toolkit.mapping.pipeline import MappingOptions, MappingResult, build_map
from toolkit.mapping.recovery import OdometryResult, RecoveryOptions, checked_odometry
from toolkit.mapping.submaps import Submap, _first_per_voxel

log = logging.getLogger(__name__)

#: scan mapping defaults: GICP between single scans, loose odometry factors (rough priors)
SCAN_GRAPH_DEFAULTS = dict(odom_sigma_m_per_m=0.1, odom_sigma_m_min=0.1, odom_sigma_deg_per_m=1.0,
                           odom_sigma_deg_min=1.0)


def scan_mapping_options(**overrides) -> MappingOptions:
    """`MappingOptions` for whole scans: GICP matcher, one node per scan, loose odometry sigmas."""
    from toolkit.mapping.graph import GraphOptions

    base = dict(matcher="gicp", submap_voxel_m=0.1, ndt_consecutive_skip=2, loop_radius_m=6.0,
                loop_min_separation_m=15.0, loop_stride=1, ahrs_priors=False,
                graph=GraphOptions(**SCAN_GRAPH_DEFAULTS))
    base.update(overrides)
    return MappingOptions(**base)


@dataclasses.dataclass
class ScanMappingResult:
    """Odometry (with health), the graph result over the registered scans, the final poses."""

    odometry: OdometryResult
    nodes: np.ndarray  # scan index of each graph node
    graph: MappingResult
    trajectory: Trajectory  # one pose per scan (optimised where the scan is a node)
    submaps: list[Submap]


def map_scans(frames: Sequence[tuple], priors: np.ndarray | None = None,
              options: MappingOptions | None = None, odometry: RecoveryOptions = RecoveryOptions(),
              progress: Callable | None = None, odometry_result: OdometryResult | None = None) -> ScanMappingResult:
    """Map whole scans `frames[k] -> (points (N,3) sensor frame, t[, intensity])` (see the module docstring).

    Each scan is read twice (odometry, then nodes), so a long folder is never held whole beyond
    the nodes' voxelised points (`options.submap_voxel_m`). `odometry_result`: a checked odometry
    run of the same frames, priors and `odometry` options to reuse (e.g. to compare graph options
    on one odometry).
    """
    opts = scan_mapping_options() if options is None else options
    n = len(frames)
    if odometry_result is not None:
        if len(odometry_result.health) != n:
            raise ValueError(f"odometry_result holds {len(odometry_result.health)} frames, not {n}")
        odo = odometry_result
    else:
        odo = checked_odometry((frames[k] for k in range(n)), odometry, priors=priors, progress=progress, total=n)
    good = np.array([h.accepted for h in odo.health])
    nodes = np.flatnonzero(good)
    if len(nodes) < 2:
        raise ValueError(f"mapping: only {len(nodes)} of {n} scans registered; need at least 2 ({odo.summary()})")
    subs = []
    it = progress(nodes, total=len(nodes), desc="nodes", unit="scan") if progress else nodes
    for node_id, k in enumerate(it):
        item = frames[int(k)]  # (points, t) or (points, t, intensity)
        pts, t = item[0], item[1]
        inten = item[2] if len(item) > 2 else None
        r = np.linalg.norm(pts, axis=1)
        sel = np.flatnonzero((r >= odometry.min_range_m) & (r <= odometry.max_range_m))
        if opts.submap_voxel_m > 0 and len(sel):
            sel = sel[_first_per_voxel(pts[sel], opts.submap_voxel_m)]
        subs.append(Submap(node_id, float(t), odo.trajectory.poses[k].copy(), pts[sel].astype(np.float32),
                           np.full(len(sel), float(t)), None if inten is None else np.asarray(inten)[sel]))
    odom_poses = None if priors is None else np.asarray(priors, dtype=np.float64)[nodes]
    res = build_map(subs, None, opts, progress=progress, odometry_poses=odom_poses)
    poses = odo.trajectory.poses.copy()
    poses[nodes] = res.poses
    # frames left out: moved with the correction of the node before them
    for k in np.flatnonzero(~good):
        prev = nodes[nodes < k]
        if len(prev):
            j = int(np.flatnonzero(nodes == prev[-1])[0])
            poses[k] = res.poses[j] @ np.linalg.inv(res.initial_poses[j]) @ poses[k]
    log.info("scan mapping: %d scans, %d nodes, %s", n, len(nodes), odo.summary())
    return ScanMappingResult(odo, nodes, res, Trajectory(odo.trajectory.t, poses), subs)


def pairwise_icp(clouds: Sequence, poses: np.ndarray, pairs: Sequence[tuple[int, int]],
                 max_distance_m: tuple[float, ...] = (1.0, 0.5, 0.2, 0.1)) -> np.ndarray:
    """(len(pairs),4,4) relative poses i←j a coarse-to-fine point-to-plane ICP (Open3D) finds from
    those of `poses`; `clouds`: Open3D clouds with normals, in their scan frames."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    out = relative_poses(poses, pairs)
    for k, (i, j) in enumerate(pairs):
        T = out[k]
        for d in max_distance_m:
            T = np.asarray(reg.registration_icp(clouds[j], clouds[i], float(d), T,
                                                reg.TransformationEstimationPointToPlane(),
                                                reg.ICPConvergenceCriteria(max_iteration=50)).transformation)
        out[k] = T
    return out


def pairwise_corrections(clouds: Sequence, poses: np.ndarray, pairs: Sequence[tuple[int, int]],
                         max_distance_m: tuple[float, ...] = (1.0, 0.5, 0.2, 0.1)) -> np.ndarray:
    """Self-consistency of a map (issue 16): for each overlapping pair (i, j), the correction
    (metres, degrees) a fine coarse-to-fine point-to-plane ICP (`pairwise_icp`) still applies to
    the relative pose i←j of `poses`."""
    icp = pairwise_icp(clouds, poses, pairs, max_distance_m)
    return _sizes(np.linalg.inv(relative_poses(poses, pairs)) @ icp)


def relative_poses(poses: np.ndarray, pairs: Sequence[tuple[int, int]]) -> np.ndarray:
    """(len(pairs),4,4) relative poses i←j of `poses` (none for no pairs)."""
    ij = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    P = np.asarray(poses, dtype=np.float64)
    return np.linalg.inv(P[ij[:, 0]]) @ P[ij[:, 1]]


def triplet_residuals(clouds: Sequence, poses: np.ndarray,
                      max_distance_m: tuple[float, ...] = (1.0, 0.5, 0.2, 0.1)) -> np.ndarray:
    """The floor of `pairwise_corrections` itself: for every triplet (i, i+1, i+2), how far the
    ICP's i←i+1←i+2 misses its own i←i+2 (metres, degrees). A measure whose loops do not close
    within x cannot judge a map much below x per pair; no map is needed (`poses` only starts it)."""
    n = len(poses)
    if n < 3:
        return np.empty((0, 2))
    one = pairwise_icp(clouds, poses, [(i, i + 1) for i in range(n - 1)], max_distance_m)
    two = pairwise_icp(clouds, poses, [(i, i + 2) for i in range(n - 2)], max_distance_m)
    return _sizes(one[:-1] @ one[1:] @ np.linalg.inv(two))


def _sizes(T: np.ndarray) -> np.ndarray:
    """(N,2) translation (m) and rotation angle (degrees) of (N,4,4) transforms."""
    from scipy.spatial.transform import Rotation

    T = np.asarray(T, dtype=np.float64).reshape(-1, 4, 4)
    if len(T) == 0:  # SciPy's Rotation takes no empty stack
        return np.empty((0, 2))
    return np.c_[np.linalg.norm(T[:, :3, 3], axis=1), np.degrees(Rotation.from_matrix(T[:, :3, :3]).magnitude())]


@dataclasses.dataclass(frozen=True)
class PlanarThickness:
    """How thin the map's planar surfaces are (issue 16), over the cells where at least two scans
    each see a plane: the RMS point-to-plane distance of all scans' points together (`merged_m`,
    median over cells) against that of one scan's points alone (`single_m`, its noise)."""

    merged_m: float
    single_m: float
    cells: int

    @property
    def ratio(self) -> float:
        """merged / single: 1 when the scans lie on each other as well as one scan's noise allows."""
        return self.merged_m / self.single_m


def planar_thickness(points_world: Sequence[np.ndarray], cell_m: float = 2.0, min_points: int = 10,
                     max_flatness: float = 0.05) -> PlanarThickness:
    """`PlanarThickness` of scans already in the world frame (one (N,3) array per scan).

    A cell counts when ≥ 2 scans have ≥ `min_points` points in it and each one's own points are
    planar (smallest / middle covariance eigenvalue ≤ `max_flatness`); the RMS distance to the
    best plane is the square root of the smallest eigenvalue. Hand-written, vectorised: the
    per-(cell, scan) covariances come from summed moments (np.add.at), so the merged cell's
    covariance is the sum of its scans' moments, with no second pass over the points.
    """
    cells, owners, blocks = [], [], []
    for s, p in enumerate(points_world):
        p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
        p = p[np.isfinite(p).all(axis=1)]
        if len(p) == 0:
            continue
        key = np.floor(p / cell_m).astype(np.int64)
        uk, inv = np.unique(key, axis=0, return_inverse=True)
        inv = inv.reshape(-1)
        m = np.zeros((len(uk), 10))  # n, sum x (3), sum x x^T (6: xx yy zz xy xz yz)
        np.add.at(m[:, 0], inv, 1.0)
        np.add.at(m[:, 1:4], inv, p)
        np.add.at(m[:, 4:10], inv, np.c_[p * p, p[:, 0] * p[:, 1], p[:, 0] * p[:, 2], p[:, 1] * p[:, 2]])
        ok = m[:, 0] >= min_points
        cells.append(uk[ok])
        owners.append(np.full(int(ok.sum()), s))
        blocks.append(m[ok])
    if not cells:
        return PlanarThickness(float("nan"), float("nan"), 0)
    cells_a, m = np.concatenate(cells), np.concatenate(blocks)

    def eig(mm: np.ndarray) -> np.ndarray:
        n = mm[:, :1]
        mu = mm[:, 1:4] / n
        c = np.empty((len(mm), 3, 3))
        sq = mm[:, 4:10] / n
        c[:, 0, 0], c[:, 1, 1], c[:, 2, 2] = (sq[:, i] - mu[:, i] ** 2 for i in range(3))
        c[:, 0, 1] = c[:, 1, 0] = sq[:, 3] - mu[:, 0] * mu[:, 1]
        c[:, 0, 2] = c[:, 2, 0] = sq[:, 4] - mu[:, 0] * mu[:, 2]
        c[:, 1, 2] = c[:, 2, 1] = sq[:, 5] - mu[:, 1] * mu[:, 2]
        return np.clip(np.linalg.eigvalsh(c), 0.0, None)  # ascending

    ev = eig(m)
    planar = ev[:, 0] <= max_flatness * np.maximum(ev[:, 1], 1e-12)
    uc, cid = np.unique(cells_a, axis=0, return_inverse=True)
    cid = cid.reshape(-1)
    n_scans = np.bincount(cid, minlength=len(uc))
    n_planar = np.bincount(cid, weights=planar.astype(float), minlength=len(uc))
    good = (n_scans >= 2) & (n_planar == n_scans)
    if not good.any():
        return PlanarThickness(float("nan"), float("nan"), 0)
    merged = np.zeros((len(uc), 10))
    np.add.at(merged, cid, m)
    merged_rms = np.sqrt(eig(merged[good])[:, 0])
    single_rms = np.sqrt(ev[good[cid], 0])
    return PlanarThickness(float(np.median(merged_rms)), float(np.median(single_rms)), int(good.sum()))
