"""KISS-ICP lidar odometry on whole sweeps: sweep cutting and registration against truth."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.mapping.kiss import iter_sweeps, kiss_icp_odometry


def test_sweeps_are_cut_at_angle_wraps():
    t = np.arange(0.0, 2.0, 1e-3)
    ang = np.mod(2 * np.pi * 1.5 * t + 1.0, 2 * np.pi)  # 1.5 rev/s, starting mid-sweep
    pts = np.column_stack([t, t, t])
    chunks = [(pts[s:s + 137], t[s:s + 137], ang[s:s + 137]) for s in range(0, len(t), 137)]
    sweeps = list(iter_sweeps(chunks))
    wraps = np.flatnonzero(np.diff(ang) < -np.pi) + 1
    assert len(sweeps) == len(wraps) - 1  # partial first and last sweeps dropped
    for (p, tt), a, b in zip(sweeps, wraps[:-1], wraps[1:], strict=True):
        np.testing.assert_array_equal(tt, t[a:b])
        np.testing.assert_array_equal(p[:, 0], t[a:b])


@pytest.mark.slow
def test_kiss_icp_follows_the_truth_over_a_short_stretch(synthetic_run):
    run = synthetic_run
    sel = (run.t > 3.0) & (run.t < 15.0)
    t, p = run.t[sel], run.points[sel]
    ang = np.mod(2 * np.pi * (200.0 / 60.0) * t, 2 * np.pi)
    chunks = [(p[s:s + 50_000], t[s:s + 50_000], ang[s:s + 50_000]) for s in range(0, len(t), 50_000)]
    first_end = t[np.flatnonzero(np.diff(ang) < -np.pi)[1]]
    traj = kiss_icp_odometry(iter_sweeps(chunks), run.extrinsic, voxel_size=0.5, max_range=60.0,
                             initial_pose=run.truth.interpolate(np.array([first_end]))[0])
    assert len(traj) > 30
    assert np.all(np.diff(traj.t) > 0.25) and np.all(np.diff(traj.t) < 0.35)  # one pose per 0.3 s sweep
    truth = run.truth.interpolate(traj.t)
    moved_true = truth[-1, :3, 3] - truth[0, :3, 3]
    moved_kiss = traj.positions[-1] - traj.positions[0]
    assert np.linalg.norm(moved_true) > 4.0
    # direction and length of the travel agree with the truth (KISS-ICP alone drifts: loose bounds)
    cos = moved_true @ moved_kiss / np.linalg.norm(moved_true) / np.linalg.norm(moved_kiss)
    assert cos > np.cos(np.radians(15))
    assert abs(np.linalg.norm(moved_kiss) / np.linalg.norm(moved_true) - 1) < 0.3


def test_sweeps_are_grouped_whole():
    from toolkit.mapping.kiss import group_sweeps

    sweeps = [(np.full((k + 1, 3), k, float), np.arange(k + 1) + 10.0 * k) for k in range(7)]
    frames = list(group_sweeps(iter(sweeps), 3))
    assert len(frames) == 2  # the 7th sweep alone is no whole frame
    np.testing.assert_array_equal(frames[1][0][:, 0], np.repeat([3.0, 4.0, 5.0], [4, 5, 6]))
    np.testing.assert_array_equal(frames[0][1], np.r_[sweeps[0][1], sweeps[1][1], sweeps[2][1]])


def test_gyro_delta_integrates_body_rates():
    from scipy.spatial.transform import Rotation

    from toolkit.mapping.kiss import gyro_delta

    t = np.arange(0.0, 2.0, 0.01)
    w = np.tile([0.0, 0.0, 0.5], (len(t), 1))
    np.testing.assert_allclose(gyro_delta(t, w, 0.3, 1.3), Rotation.from_euler("z", 0.5).as_matrix(), atol=1e-9)
    np.testing.assert_allclose(gyro_delta(t, w, 1.0, 1.0), np.eye(3))


@pytest.mark.slow
def test_kiss_icp_with_gyro_follows_a_turn(synthetic_run):
    from scipy.spatial.transform import Rotation

    run = synthetic_run
    yaw = np.unwrap(Rotation.from_matrix(run.truth.poses[:, :3, :3]).as_euler("xyz")[:, 2])
    t_turn = run.truth.t[np.flatnonzero(np.abs(yaw - yaw[0]) > np.radians(45))[0]]
    sel = (run.t > t_turn - 8.0) & (run.t < t_turn + 8.0)
    t, p = run.t[sel], run.points[sel]
    ang = np.mod(2 * np.pi * (200.0 / 60.0) * t, 2 * np.pi)
    chunks = [(p[s:s + 50_000], t[s:s + 50_000], ang[s:s + 50_000]) for s in range(0, len(t), 50_000)]
    gyro = (run.imu.t, run.imu.angular_velocity)
    traj = kiss_icp_odometry(iter_sweeps(chunks), run.extrinsic, voxel_size=0.5, max_range=60.0,
                             sweeps_per_frame=2, gyro=gyro)
    truth = run.truth.interpolate(traj.t)
    turned_true = Rotation.from_matrix(truth[0, :3, :3].T @ truth[-1, :3, :3]).magnitude()
    err = Rotation.from_matrix((truth[0, :3, :3].T @ truth[-1, :3, :3]).T
                               @ traj.poses[0, :3, :3].T @ traj.poses[-1, :3, :3]).magnitude()
    assert turned_true > np.radians(60)
    assert np.degrees(err) < 3.0
