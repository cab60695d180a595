"""Lidar-only odometry with KISS-ICP on whole sweeps (paper §5, "lidar odometry" alternative).

KISS-ICP deskews each frame with a constant-velocity model over the frame's own per-point
times, so a frame must be one whole sweep: one mirror revolution for the rig (split where the
encoder angle wraps), one head revolution for a VLP-16 (split where the azimuth wraps). Its
voxel size is set, as KISS-ICP wants, only through `kiss_icp.config.load_config` (a YAML file).
KISS-ICP returns the pose of each deskewed frame at the end of the sweep (normalised time 1).
"""

from __future__ import annotations

import logging
import os
import tempfile
from collections.abc import Callable, Iterable, Iterator

import numpy as np

from toolkit.unwarp.trajectory import Trajectory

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


def kiss_icp_odometry(sweeps: Iterable[tuple[np.ndarray, np.ndarray]], extrinsic: np.ndarray | None = None,
                      voxel_size: float = 0.5, max_range: float = 60.0, min_range: float = 1.0,
                      initial_pose: np.ndarray | None = None, progress: Callable | None = None) -> Trajectory:
    """Register sensor-frame sweeps with KISS-ICP; return world←base_link poses at sweep ends.

    `extrinsic` is base_link←sensor; the world frame is the base_link at the first sweep's end
    moved by `initial_pose` (identity if None).
    """
    from kiss_icp.config import load_config
    from kiss_icp.kiss_icp import KissICP

    ext = np.eye(4) if extrinsic is None else np.asarray(extrinsic, dtype=np.float64)
    fd, cfg_path = tempfile.mkstemp(suffix=".yaml", prefix="kiss_icp_")
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(f"data:\n  max_range: {float(max_range)}\n  min_range: {float(min_range)}\n  deskew: true\n"
                     f"mapping:\n  voxel_size: {float(voxel_size)}\n")
        config = load_config(cfg_path)
    finally:
        os.unlink(cfg_path)
    odom = KissICP(config=config)
    times, poses = [], []
    it = progress(sweeps, desc="KISS-ICP", unit="sweep") if progress else sweeps
    for pts, t in it:
        if len(pts) < 100:
            continue
        span = float(np.max(t) - np.min(t))
        stamps = (t - np.min(t)) / span if span > 0 else np.zeros(len(t))  # KISS-ICP wants [0, 1] per frame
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
