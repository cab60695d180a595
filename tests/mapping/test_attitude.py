"""Roll/pitch priors of the graph: AHRS averaged per node and accelerometer gravity, vs truth."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from toolkit.mapping.pipeline import accelerometer_gravity, gravity_in_body, windowed_gravity
from toolkit.mapping.submaps import node_times
from toolkit.unwarp import Trajectory

pytestmark = pytest.mark.slow  # the synthetic mapping run (~10 s)


def _tilt_error_deg(up_body: np.ndarray, truth: Trajectory, t: np.ndarray) -> np.ndarray:
    """World-frame tilt (about x, y) of the measured 'up' directions, in degrees (N,2)."""
    rot, _ = truth.rotation_translation_at(t)
    up_world = rot.apply(up_body / np.linalg.norm(up_body, axis=1, keepdims=True))
    return np.degrees(np.column_stack([np.arctan2(-up_world[:, 1], up_world[:, 2]),
                                       np.arctan2(up_world[:, 0], up_world[:, 2])]))


def _attitude(run) -> Trajectory:
    poses = np.tile(np.eye(4), (len(run.imu.t), 1, 1))
    poses[:, :3, :3] = run.imu.orientation.as_matrix()
    return Trajectory(run.imu.t, poses)


def test_accelerometer_priors_carry_no_mean_tilt(synthetic_run):
    run = synthetic_run
    node_t = node_times(run.ekf, 1.5)[:-1]
    att = _attitude(run)
    single = _tilt_error_deg(gravity_in_body(att, node_t), run.truth, node_t)
    win, win_sigma = windowed_gravity(att, run.ekf, node_t, 0.5, 2.0)
    windowed = _tilt_error_deg(win, run.truth, node_t)
    acc, acc_sigma = accelerometer_gravity(run.imu.t, run.imu.linear_acceleration, run.ekf, node_t)
    accel = _tilt_error_deg(acc, run.truth, node_t)
    # one AHRS sample per node: errors of ~0.5°; averaging over the node's span shrinks them
    assert np.sqrt(np.mean(single**2)) > 0.25
    assert np.sqrt(np.mean(windowed**2)) < 0.8 * np.sqrt(np.mean(single**2))
    assert np.all(win_sigma < np.radians(0.5)) and np.all(win_sigma > 0)
    # the accelerometer with the platform's acceleration removed: unbiased, small per node
    assert np.all(np.abs(accel.mean(axis=0)) < 0.02)
    assert np.sqrt(np.mean(accel**2)) < 0.1
    assert np.all(acc_sigma >= np.radians(0.02) - 1e-12) and np.all(acc_sigma < np.radians(0.2))


def test_accelerometer_removes_the_platform_acceleration():
    # a level platform accelerating along x at 1 m/s²: the raw specific force tilts 5.8°, the prior does not
    t = np.arange(0.0, 10.0, 0.01)
    poses = np.tile(np.eye(4), (len(t), 1, 1))
    poses[:, 0, 3] = 0.5 * t**2
    traj = Trajectory(t, poses)
    f = np.tile([1.0, 0.0, 9.81], (len(t), 1))
    g, _ = accelerometer_gravity(t, f, traj, np.array([1.0, 4.0, 7.0]))
    np.testing.assert_allclose(g, np.tile([0.0, 0.0, 1.0], (3, 1)), atol=1e-6)
    # and a rotating platform: the samples are rotated into the node's frame before averaging
    yaw = 0.3 * t
    poses = np.tile(np.eye(4), (len(t), 1, 1))
    poses[:, :3, :3] = Rotation.from_euler("z", yaw[:, None]).as_matrix() @ Rotation.from_euler("x", 0.01).as_matrix()
    traj = Trajectory(t, poses)
    f = Rotation.from_matrix(poses[:, :3, :3]).inv().apply(np.tile([0.0, 0.0, 9.81], (len(t), 1)))
    g, _ = accelerometer_gravity(t, f, traj, np.array([1.0, 4.0, 7.0]))
    expect = Rotation.from_euler("x", 0.01).inv().apply([0.0, 0.0, 1.0])
    np.testing.assert_allclose(g, np.tile(expect, (3, 1)), atol=1e-6)
