"""A synthetic mobile-mapping run and its grading, shared by the mapping tests (fixtures in
tests/mapping/conftest.py build it once per session).

The sensor is a stand-in with the mirror rig's field of view (a 360° band from −34.5° to +3.9°
elevation, swept at 200 RPM, 2 cm range noise) ray-cast from the truth trajectory of the robot
simulator, so the mapping stages are graded independently of the rig simulator.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import open3d as o3d

from toolkit.geometry.trajectory import Trajectory


@dataclasses.dataclass
class SyntheticRun:
    scene: object
    truth: Trajectory
    ekf: Trajectory
    extrinsic: np.ndarray
    t: np.ndarray
    points: np.ndarray
    imu: object = None  # toolkit.odometry.AhrsReadings (attitude, gyro, accelerometer)


def band_scan(scene, truth: Trajectory, extrinsic: np.ndarray, t: np.ndarray, seed: int,
              noise_m: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """Sensor-frame points and times of the band sensor along `truth` (returns hits only)."""
    rng = np.random.default_rng(seed)
    az = 2 * np.pi * (200.0 / 60.0) * t + rng.uniform(-0.05, 0.05, len(t))
    el = np.deg2rad(rng.uniform(-34.5, 3.9, len(t)))
    d_s = np.column_stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    T = truth.interpolate(t)
    rot = np.einsum("nij,jk->nik", T[:, :3, :3], extrinsic[:3, :3])
    origin = np.einsum("nij,j->ni", T[:, :3, :3], extrinsic[:3, 3]) + T[:, :3, 3]
    dist, *_ = scene.cast(origin, np.einsum("nij,nj->ni", rot, d_s))
    ok = np.isfinite(dist) & (dist > 0.5) & (dist < 60.0)
    dist = dist + rng.normal(0.0, noise_m, len(dist))
    return d_s[ok] * dist[ok, None], t[ok]


def surface_distance(scene, xyz: np.ndarray) -> np.ndarray:
    """Unsigned distance of points to the scene's truth mesh."""
    return scene.raycaster.compute_distance(o3d.core.Tensor(xyz.astype(np.float32))).numpy()


def room_points(rng: np.random.Generator, n: int = 6000) -> np.ndarray:
    """Points on the floor, three walls and a pillar (planes in every direction)."""
    u = rng.uniform(0, 1, (n, 2))
    floor = np.c_[12 * u[:, 0] - 6, 10 * u[:, 1] - 5, np.zeros(n)]
    wall_x = np.c_[np.full(n, 6.0), 10 * u[:, 0] - 5, 3 * u[:, 1]]
    wall_y = np.c_[12 * u[:, 0] - 6, np.full(n, 5.0), 3 * u[:, 1]]
    wall_y2 = np.c_[12 * u[:, 0] - 6, np.full(n, -5.0), 3 * u[:, 1]]
    pillar = np.c_[np.full(n // 4, 1.0), 0.5 * u[: n // 4, 0], 3 * u[: n // 4, 1]]
    return np.concatenate([floor, wall_x, wall_y, wall_y2, pillar])
