"""The odometry EKF (toolkit.odometry) on a simulated drive, graded against the drive's truth."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from toolkit.odometry import EkfConfig, ekf_localization
from toolkit.sim.robot import RobotNoise, ahrs, drive_path, wheel_odometry

WAYPOINTS = np.array([[0.0, 0.0], [24.0, 0.0], [24.0, 10.0], [0.0, 10.0]])


@pytest.mark.slow
def test_ekf_beats_wheel_odometry():
    truth = drive_path(WAYPOINTS, loop=True, seed=4)
    odom = wheel_odometry(truth, seed=4)
    imu = ahrs(truth, seed=4)
    ekf = ekf_localization(odom, imu)
    e_ekf = np.linalg.norm(ekf.positions - truth.trajectory.interpolate(ekf.t)[:, :3, 3], axis=1)
    e_odo = np.linalg.norm(odom.trajectory.positions - truth.trajectory.interpolate(odom.t)[:, :3, 3], axis=1)
    assert e_ekf.max() < 0.6 < e_odo.max()
    assert e_ekf.max() > 0.05  # the filter still drifts: mapping has something to correct
    true_rot = Rotation.from_matrix(truth.trajectory.interpolate(ekf.t)[:, :3, :3])
    att = (ekf.rotations * true_rot.inv()).as_rotvec()
    assert np.degrees(np.linalg.norm(att, axis=1)).max() < 3.0


def test_noise_free_straight_drive_is_followed_exactly():
    """Without sensor errors the filter must reproduce a straight 0.5 m/s drive (no bias, no lag)."""
    truth = drive_path(np.array([[0.0, 0.0], [8.0, 0.0]]), seed=1)
    quiet = RobotNoise(odom_scale_error=0.0, odom_yaw_scale_error=0.0, odom_yaw_rate_bias=0.0, odom_v_sigma=0.0,
                       odom_w_sigma=0.0, ahrs_rp_static_deg=0.0, ahrs_rp_dynamic_deg=0.0, ahrs_yaw_drift_deg_per_min=0.0,
                       ahrs_yaw_sigma_deg=0.0, gyro_sigma=0.0, gyro_bias=0.0, accel_sigma=0.0)  # fmt: skip
    ekf = ekf_localization(wheel_odometry(truth, quiet, seed=1), ahrs(truth, quiet, seed=1), EkfConfig())
    err = np.linalg.norm(ekf.positions - truth.trajectory.interpolate(ekf.t)[:, :3, 3], axis=1)
    assert err.max() < 0.05
    yaw = Rotation.from_matrix(ekf.poses[:, :3, :3]).as_euler("ZYX")[:, 0]
    assert np.degrees(np.abs(yaw)).max() < 0.5
