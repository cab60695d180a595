"""Lidar-only odometry with KISS-ICP on whole sweeps (paper §5, "lidar odometry" alternative).

KISS-ICP deskews each frame with a constant-velocity model over the frame's own per-point
times, so a frame must be one whole sweep: one mirror revolution for the rig (split where the
encoder angle wraps), one head revolution for a VLP-16 (split where the azimuth wraps). Its
voxel size is set, as KISS-ICP wants, only through `kiss_icp.config.load_config` (a YAML file).
KISS-ICP returns the pose of each deskewed frame at the end of the sweep (normalised time 1).

One mirror revolution (0.6 s, ~27 k points at decimate 2) is too sparse a frame for the rig:
most returns are the near floor, whose ring pattern moves with the robot, and the walls are
thin, so frame-to-map ICP drifts in yaw (measured on the simulated NPP run: 3.9° of yaw in the
first 80 s, end error 2.6 m). `sweeps_per_frame` concatenates whole consecutive sweeps into
one frame (with their own per-point times, so KISS-ICP's constant-velocity deskew still
applies); three revolutions (1.8 s) cut the yaw drift over the same stretch to 0.04°, but then
a turn in place (17° per revolution) is lost; with the gyro rotation prior (`gyro`), two
revolutions per frame gave 0.5° of yaw over the straight and 0.3° over a 90° turn.
"""

from __future__ import annotations

import logging
import os
import tempfile
from collections.abc import Callable, Iterable, Iterator

import numpy as np

from toolkit.geometry.trajectory import Trajectory

log = logging.getLogger(__name__)


def iter_sweeps(chunks: Iterable[tuple[np.ndarray, np.ndarray, np.ndarray]]
                ) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Re-cut (points, t, angle) chunks into whole sweeps (points, t): a sweep ends where the
    angle drops by more than π (wraps). The partial sweeps at either end are dropped."""
    pend_p: list[np.ndarray] = []
    pend_t: list[np.ndarray] = []
    last_angle = None
    started = False
    for pts, t, ang in chunks:
        if len(t) == 0:
            continue
        prev = np.r_[ang[0] if last_angle is None else last_angle, ang[:-1]]
        cuts = np.flatnonzero(ang - prev < -np.pi)
        last_angle = ang[-1]
        s = 0
        for c in cuts:
            pend_p.append(pts[s:c])
            pend_t.append(t[s:c])
            if started:
                yield np.concatenate(pend_p), np.concatenate(pend_t)
            started = True
            pend_p, pend_t = [], []
            s = c
        pend_p.append(pts[s:])
        pend_t.append(t[s:])


def group_sweeps(sweeps: Iterable[tuple[np.ndarray, np.ndarray]], n: int
                 ) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Concatenate every `n` consecutive whole sweeps into one frame (a trailing partial group is
    dropped)."""
    if n < 1:
        raise ValueError("sweeps per frame must be at least 1")
    pend: list[tuple[np.ndarray, np.ndarray]] = []
    for sw in sweeps:
        pend.append(sw)
        if len(pend) == n:
            yield np.concatenate([p for p, _ in pend]), np.concatenate([t for _, t in pend])
            pend = []


def gyro_delta(t: np.ndarray, omega: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """Rotation (3,3) body(t0) ← body(t1) integrated from body rates `omega` (N,3) at times `t`."""
    from scipy.spatial.transform import Rotation

    if t1 <= t0:
        return np.eye(3)
    edges = np.r_[t0, t[(t > t0) & (t < t1)], t1]
    mid = 0.5 * (edges[:-1] + edges[1:])
    w = np.column_stack([np.interp(mid, t, omega[:, c]) for c in range(3)])
    rot = Rotation.identity()
    for r in Rotation.from_rotvec(w * np.diff(edges)[:, None]):
        rot = rot * r
    return rot.as_matrix()


def kiss_icp_odometry(sweeps: Iterable[tuple[np.ndarray, np.ndarray]], extrinsic: np.ndarray | None = None,
                      voxel_size: float = 0.5, max_range: float = 60.0, min_range: float = 1.0,
                      initial_pose: np.ndarray | None = None, progress: Callable | None = None,
                      deskew: bool = True, sweeps_per_frame: int = 1,
                      fixed_threshold: float | None = None,
                      gyro: tuple[np.ndarray, np.ndarray] | None = None) -> Trajectory:
    """Register sensor-frame sweeps with KISS-ICP; return world←base_link poses at sweep ends.

    `extrinsic` is base_link←sensor; the world frame is the base_link at the first frame's end
    moved by `initial_pose` (identity if None). KISS-ICP estimates sensor poses S_k (sensor_0 ←
    sensor_k), so the base_link poses are ext · S_k · ext⁻¹. `sweeps_per_frame` > 1 registers
    groups of whole sweeps (`group_sweeps`). `gyro` (t, body rates (N,3) in base_link, rad/s)
    replaces the rotation of KISS-ICP's constant-velocity prediction (and deskew) by the
    integrated gyro rotation over the frame (`gyro_delta`): lidar-only KISS-ICP cannot follow the
    robot's turns in place (28°/s, 17° per 0.6 s mirror revolution, unpredicted by a constant
    velocity after a straight run) — measured on the simulated NPP run it sees 16° of a 90° turn.
    """
    from kiss_icp.config import load_config
    from kiss_icp.kiss_icp import KissICP

    ext = np.eye(4) if extrinsic is None else np.asarray(extrinsic, dtype=np.float64)
    fd, cfg_path = tempfile.mkstemp(suffix=".yaml", prefix="kiss_icp_")
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(f"data:\n  max_range: {float(max_range)}\n  min_range: {float(min_range)}\n  deskew: {str(bool(deskew)).lower()}\n"
                     f"mapping:\n  voxel_size: {float(voxel_size)}\n")
            if fixed_threshold is not None:
                fh.write(f"adaptive_threshold:\n  fixed_threshold: {float(fixed_threshold)}\n")
        config = load_config(cfg_path)
    finally:
        os.unlink(cfg_path)
    odom = KissICP(config=config)
    times, poses = [], []
    t_prev: float | None = None
    dt_prev = 0.0
    frames = group_sweeps(sweeps, sweeps_per_frame) if sweeps_per_frame > 1 else sweeps
    it = progress(frames, desc="KISS-ICP", unit="frame") if progress else frames
    for pts, t in it:
        if len(pts) < 100:
            continue
        span = float(np.max(t) - np.min(t))
        stamps = (t - np.min(t)) / span if span > 0 else np.zeros(len(t))  # KISS-ICP wants [0, 1] per frame
        t_end = float(np.max(t))
        if gyro is not None and t_prev is not None and dt_prev > 0:
            base_prev = ext @ odom.last_delta @ np.linalg.inv(ext)
            delta = np.eye(4)
            delta[:3, :3] = gyro_delta(gyro[0], gyro[1], t_prev, t_end)
            delta[:3, 3] = base_prev[:3, 3] * ((t_end - t_prev) / dt_prev)
            odom.last_delta = np.linalg.inv(ext) @ delta @ ext
        if t_prev is not None:
            dt_prev = t_end - t_prev
        t_prev = t_end
        odom.register_frame(np.ascontiguousarray(pts, dtype=np.float64), np.ascontiguousarray(stamps, dtype=np.float64))
        times.append(float(np.max(t)))
        poses.append(odom.last_pose.copy())
    if len(times) < 2:
        raise ValueError("KISS-ICP: fewer than two usable sweeps")
    S = np.stack(poses)
    base = np.einsum("ij,njk,kl->nil", ext, S, np.linalg.inv(ext))
    if initial_pose is not None:
        base = np.einsum("ij,njk->nik", np.asarray(initial_pose, dtype=np.float64), base)
    t = np.asarray(times)
    keep = np.r_[True, np.diff(t) > 0]
    log.info("KISS-ICP: %d sweeps registered", int(keep.sum()))
    return Trajectory(t[keep], base[keep])
