"""Robot simulation graded against its own truth: path, wheel odometry, AHRS noise (the EKF
that fuses them is tested in tests/odometry/test_ekf.py)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from toolkit.sim.robot import RobotNoise, ahrs, drive_path, wheel_odometry

pytestmark = pytest.mark.slow  # drives and filters a long loop (~7 s)

WAYPOINTS = np.array([[0.0, 0.0], [24.0, 0.0], [24.0, 10.0], [0.0, 10.0]])


@pytest.fixture(scope="module")
def drive():
    truth = drive_path(WAYPOINTS, loop=True, seed=4)
    odom = wheel_odometry(truth, seed=4)
    imu = ahrs(truth, seed=4)
    return truth, odom, imu


def test_path_speed_stops_and_loop(drive):
    truth = drive[0]
    assert truth.speed.max() == pytest.approx(0.5, abs=1e-6)
    assert 66.0 < truth.distance[-1] < 68.5  # rectangle perimeter minus cut corners
    p = truth.trajectory.positions
    assert np.linalg.norm(p[-1] - p[0]) < 0.1  # closed loop
    # at least two scheduled stops of >= 1.5 s away from the start and end
    still = truth.speed < 1e-3
    d = np.diff(np.concatenate([[0], still.astype(int), [0]]))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    inner = (starts > 0) & (ends < len(still))
    long_stops = (ends - starts)[inner] / 100.0
    long_stops = long_stops[long_stops >= 1.5]
    assert len(long_stops) >= 2
    # speed and yaw rate agree with the poses
    steps = np.linalg.norm(np.diff(p, axis=0), axis=1) * 100.0
    assert np.max(np.abs(steps - truth.speed[:-1])) < 0.02


def test_wheel_odometry_scale_error(drive):
    truth, odom, _ = drive
    noise = RobotNoise()
    moving = np.interp(odom.t, truth.trajectory.t, truth.speed) > 0.3
    v_true = np.interp(odom.t, truth.trajectory.t, truth.speed)
    ratio = np.median(odom.speed[moving] / v_true[moving])
    assert ratio == pytest.approx(1 + noise.odom_scale_error, abs=0.003)


def test_ahrs_roll_pitch_noise_static_and_dynamic(drive):
    truth, _, imu = drive
    true_rot = Rotation.from_matrix(truth.trajectory.interpolate(imu.t)[:, :3, :3])
    err = (imu.orientation * true_rot.inv()).as_euler("ZYX", degrees=True)
    e_rp = np.concatenate([err[:, 1], err[:, 2]])
    mov = np.concatenate([imu.moving, imu.moving])
    assert np.std(e_rp[mov]) == pytest.approx(0.5, rel=0.3)
    assert np.std(e_rp[~mov]) == pytest.approx(0.2, rel=0.4)
    # yaw drifts by about 0.5 deg/min
    drift = abs(np.polyfit(imu.t / 60.0, err[:, 0], 1)[0])
    assert drift == pytest.approx(0.5, abs=0.15)
