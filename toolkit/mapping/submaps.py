"""Submaps (paper §5): undistorted points aggregated over a travelled distance into one node.

Each submap k starts when the platform has travelled k·D metres (D an option, e.g. 1–2 m); its
reference pose is the trajectory pose at that moment ("the filtered odometry at the moment of
the beginning of the aggregation is the initial guess for this node pose"), and its points are
unwarped (toolkit.unwarp) into that reference frame.
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
from scipy.spatial.transform import Rotation

from toolkit.geometry.trajectory import Trajectory

log = logging.getLogger(__name__)

#: at most this many submaps per run (each is a factor-graph node with NDT candidates)
MAX_NODES = 100_000


@dataclasses.dataclass
class Submap:
    """One factor-graph node: points (N,3) in the frame of `pose` (world←body at `t0`)."""

    id: int
    t0: float
    pose: np.ndarray
    points: np.ndarray
    times: np.ndarray
    intensity: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.points)

    def cloud(self, voxel_m: float):
        """Open3D point cloud of the points, voxel-downsampled (cached per voxel size)."""
        import open3d as o3d

        cache = self.__dict__.setdefault("_clouds", {})
        if voxel_m not in cache:
            pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(self.points.astype(np.float64)))
            cache[voxel_m] = pc.voxel_down_sample(voxel_m) if voxel_m > 0 else pc
        return cache[voxel_m]


def node_times(trajectory: Trajectory, distance_m: float) -> np.ndarray:
    """Times at which the travelled distance crosses 0, D, 2D, … (the submap starts)."""
    if not (np.isfinite(distance_m) and distance_m > 0):
        raise ValueError(f"submap distance must be a positive number, got {distance_m}")
    d = trajectory.travelled_distance()
    if d[-1] / distance_m > MAX_NODES:  # issue 18: 1e-6 m asked for 3.65 GB before failing
        raise ValueError(f"submap distance {distance_m} m over a {d[-1]:.1f} m path gives "
                         f"{d[-1] / distance_m:.3g} submaps (limit {MAX_NODES}); use a larger mapping.submap_distance_m")
    marks = np.arange(0.0, d[-1], distance_m)
    # first knot where d >= mark; interpolate inside the step for a continuous start time
    i = np.clip(np.searchsorted(d, marks, side="left"), 1, len(d) - 1)
    step = np.maximum(d[i] - d[i - 1], 1e-12)
    a = np.clip((marks - d[i - 1]) / step, 0.0, 1.0)
    t = trajectory.t[i - 1] + a * (trajectory.t[i] - trajectory.t[i - 1])
    t[0] = trajectory.t[0]
    return t


class SubmapBuilder:
    """Accumulate sensor points chunk by chunk into distance-based submaps (§5).

    `extrinsic` is body←sensor. Points are unwarped with `trajectory` and stored (float32) in
    their submap's reference frame; `voxel_m` > 0 keeps one point per voxel per chunk and
    submap (the first one, so its time is a real measurement time).
    """

    def __init__(self, trajectory: Trajectory, distance_m: float, extrinsic: np.ndarray | None = None,
                 voxel_m: float = 0.0):
        self.trajectory = trajectory
        self.distance_m = distance_m
        self.extrinsic = np.eye(4) if extrinsic is None else np.asarray(extrinsic, dtype=np.float64)
        self.voxel_m = voxel_m
        self.t_nodes = node_times(trajectory, distance_m)
        self.node_poses = trajectory.interpolate(self.t_nodes)
        self._inv_rot = Rotation.from_matrix(self.node_poses[:, :3, :3]).inv()
        self._parts: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {}

    def add(self, points: np.ndarray, t: np.ndarray) -> None:
        """Add sensor-frame points (N,3) with times (N,)."""
        if len(points) == 0:
            return
        ok = np.isfinite(points).all(axis=1) & (t >= self.trajectory.t[0]) & (t <= self.trajectory.t[-1])
        points, t = points[ok], t[ok]
        if len(t) == 0:  # the chunk lies outside the trajectory's time span
            return
        ext = self.extrinsic
        body = points @ ext[:3, :3].T + ext[:3, 3]
        rot, trans = self.trajectory.rotation_translation_at(t)
        world = rot.apply(body) + trans
        ids = np.clip(np.searchsorted(self.t_nodes, t, side="right") - 1, 0, len(self.t_nodes) - 1)
        order = np.argsort(ids, kind="stable")
        ids, world, t = ids[order], world[order], t[order]
        bounds = np.flatnonzero(np.diff(ids)) + 1
        for s, e in zip(np.r_[0, bounds], np.r_[bounds, len(ids)], strict=True):
            k = int(ids[s])
            local = self._inv_rot[k].apply(world[s:e] - self.node_poses[k, :3, 3])
            tt = t[s:e]
            if self.voxel_m > 0:
                keep = _first_per_voxel(local, self.voxel_m)
                local, tt = local[keep], tt[keep]
            self._parts.setdefault(k, []).append((local.astype(np.float32), tt))

    def finish(self, min_points: int = 100) -> list[Submap]:
        """The submaps with at least `min_points` points, in order of id (re-numbered 0…)."""
        out = []
        for k in sorted(self._parts):
            pts = np.concatenate([p for p, _ in self._parts[k]])
            tt = np.concatenate([t for _, t in self._parts[k]])
            if self.voxel_m > 0 and len(self._parts[k]) > 1:
                keep = _first_per_voxel(pts, self.voxel_m)
                pts, tt = pts[keep], tt[keep]
            if len(pts) < min_points:
                log.info("submap at t=%.2f s has %d points (< %d): skipped", self.t_nodes[k], len(pts), min_points)
                continue
            out.append(Submap(len(out), float(self.t_nodes[k]), self.node_poses[k].copy(), pts, tt))
        self._parts.clear()
        return out


def _first_per_voxel(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """Indices (sorted) of the first point in each occupied voxel."""
    keys = np.floor(points / voxel_m).astype(np.int64)
    keys -= keys.min(axis=0)
    dims = keys.max(axis=0) + 1
    lin = (keys[:, 0] * dims[1] + keys[:, 1]) * dims[2] + keys[:, 2]
    _, first = np.unique(lin, return_index=True)
    return np.sort(first)
