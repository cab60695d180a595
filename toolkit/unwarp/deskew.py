"""Motion unwarping (paper §5): every point moved by the pose of the platform at its own time.

A point p_i measured in the sensor frame at time t_i is, in the world frame,
    P_i = T_world←body(t_i) · T_body←sensor · p_i,
and in the reference frame of a submap whose reference pose is T_ref (world←body at the start
of the aggregation),
    P_i^ref = T_ref⁻¹ · T_world←body(t_i) · T_body←sensor · p_i.
T_world←body(t_i) comes from `Trajectory.rotation_translation_at` (vectorised SLERP + linear
interpolation). Large inputs are processed in chunks so memory stays bounded.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from toolkit.geometry.trajectory import Trajectory

CHUNK_POINTS = 1_000_000


def unwarp(points: np.ndarray, t: np.ndarray, trajectory: Trajectory,
           reference_pose: np.ndarray | None = None, extrinsic: np.ndarray | None = None,
           chunk: int = CHUNK_POINTS) -> np.ndarray:
    """Undistort sensor-frame `points` (N,3) taken at times `t` (N,) (§5).

    `extrinsic` is body←sensor (4,4) (identity if None); `reference_pose` is the world←body pose
    whose frame the output is expressed in (the world frame if None). Returns (N,3) float64.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    tt = np.asarray(t, dtype=np.float64).reshape(-1)
    if len(pts) != len(tt):
        raise ValueError(f"unwarp: {len(pts)} points but {len(tt)} times")
    if extrinsic is not None:
        ext = np.asarray(extrinsic, dtype=np.float64)
        pts = pts @ ext[:3, :3].T + ext[:3, 3]
    if reference_pose is not None:
        ref = np.asarray(reference_pose, dtype=np.float64)
        ref_rot_inv = Rotation.from_matrix(ref[:3, :3]).inv()
        ref_t = ref[:3, 3]
    out = np.empty_like(pts)
    for s in range(0, len(pts), chunk):
        e = min(s + chunk, len(pts))
        rot, trans = trajectory.rotation_translation_at(tt[s:e])
        world = rot.apply(pts[s:e]) + trans
        if reference_pose is not None:
            world = ref_rot_inv.apply(world - ref_t)
        out[s:e] = world
    return out


def distort(points_world: np.ndarray, t: np.ndarray, trajectory: Trajectory,
            extrinsic: np.ndarray | None = None) -> np.ndarray:
    """Inverse of `unwarp` to the world frame: world points → sensor frame at each point's time.

    Used to build distorted streams from known surfaces (tests, simulation).
    """
    pts = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
    rot, trans = trajectory.rotation_translation_at(t)
    body = rot.inv().apply(pts - trans)
    if extrinsic is not None:
        ext = np.asarray(extrinsic, dtype=np.float64)
        body = (body - ext[:3, 3]) @ ext[:3, :3]
    return body
