"""A short synthetic mobile-mapping run in the simulator's NPP hall, shared by the mapping tests.

The sensor here is a stand-in with the mirror rig's field of view (a 360° band from −34.5° to
+3.9° elevation, swept at 200 RPM, 2 cm range noise) ray-cast from the truth trajectory of the
robot simulator, so the mapping stages are graded independently of the rig simulator; the
end-to-end test on the real rig simulation is in tests/sim/test_mapping_dataset.py.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from toolkit.sim.robot import ahrs, drive_path, ekf_localization, wheel_odometry
from toolkit.unwarp import Trajectory


@dataclasses.dataclass
class SyntheticRun:
    scene: object
    truth: Trajectory
    ekf: Trajectory
    extrinsic: np.ndarray
    t: np.ndarray
    points: np.ndarray
    imu: object = None  # toolkit.sim.robot.AhrsReadings (attitude, gyro, accelerometer)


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


@pytest.fixture(scope="session")
def npp_scene():
    from toolkit.sim.scenes import build_scene

    return build_scene("npp")


@pytest.fixture(scope="session")
def synthetic_run(npp_scene) -> SyntheticRun:
    """A 71 m loop (≈ 150 s) around a block of the hall, 20 000 points/s."""
    wp = np.array([[10.0, 10.0], [40.0, 10.0], [40.0, 16.0], [10.0, 16.0]])
    drive = drive_path(wp, loop=True, seed=2)
    imu = ahrs(drive, seed=2)
    ekf = ekf_localization(wheel_odometry(drive, seed=2), imu)
    ext = np.eye(4)
    ext[:3, 3] = [0.1, 0.0, 0.8]
    t = np.arange(0.0, drive.trajectory.t[-1], 1.0 / 20_000)
    pts, tt = band_scan(npp_scene, drive.trajectory, ext, t, seed=2)
    return SyntheticRun(npp_scene, drive.trajectory, ekf, ext, tt, pts, imu)




def surface_distance(scene, xyz: np.ndarray) -> np.ndarray:
    """Unsigned distance of points to the scene's truth mesh."""
    import open3d as o3d

    return scene.raycaster.compute_distance(o3d.core.Tensor(xyz.astype(np.float32))).numpy()
