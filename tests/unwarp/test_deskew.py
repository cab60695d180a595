"""Unwarping graded against an analytic (exact) motion: residual distortion vs truth (§5)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from toolkit.unwarp import Trajectory, distort, unwarp


def _truth_pose(t: np.ndarray) -> np.ndarray:
    """Exact world←body poses: 0.5 m/s on a 4 m-radius circle, heading along it, rocking roll/pitch."""
    t = np.asarray(t, dtype=float)
    w = 0.5 / 4.0
    yaw = w * t + np.pi / 2
    roll = np.deg2rad(2.0) * np.sin(2 * np.pi * 0.7 * t)
    pitch = np.deg2rad(1.5) * np.sin(2 * np.pi * 0.4 * t + 0.3)
    poses = np.tile(np.eye(4), (len(t), 1, 1))
    poses[:, :3, :3] = Rotation.from_euler("ZYX", np.column_stack([yaw, pitch, roll])).as_matrix()
    poses[:, :3, 3] = np.column_stack([4 * np.cos(w * t), 4 * np.sin(w * t), 0.05 * np.sin(t)])
    return poses


def _exact_sensor_points(world: np.ndarray, t: np.ndarray, ext: np.ndarray) -> np.ndarray:
    T = _truth_pose(t)
    body = np.einsum("nji,nj->ni", T[:, :3, :3], world - T[:, :3, 3])
    return (body - ext[:3, 3]) @ ext[:3, :3]


@pytest.fixture(scope="module")
def stream():
    rng = np.random.default_rng(3)
    n = 200_000
    t = np.sort(rng.uniform(0.0, 3.0, n))
    # points on walls 8-15 m away
    world = rng.uniform(-15, 15, (n, 3))
    world[:, 2] = rng.uniform(-1, 4, n)
    ext = np.eye(4)
    ext[:3, :3] = Rotation.from_euler("xyz", [0.0, 0.1, 0.2]).as_matrix()
    ext[:3, 3] = [0.2, 0.0, 0.6]
    sensor = _exact_sensor_points(world, t, ext)
    knots_t = np.arange(0.0, 3.0 + 1e-9, 0.01)  # 100 Hz odometry
    traj = Trajectory(knots_t, _truth_pose(knots_t))
    return world, t, sensor, ext, traj


def test_interpolation_at_knots_and_midpoint():
    poses = np.tile(np.eye(4), (2, 1, 1))
    poses[1, :3, :3] = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    poses[1, :3, 3] = [2.0, -4.0, 1.0]
    traj = Trajectory(np.array([10.0, 12.0]), poses)
    got = traj.interpolate(np.array([10.0, 11.0, 12.0, 13.0]))
    np.testing.assert_allclose(got[0], poses[0], atol=1e-12)
    np.testing.assert_allclose(got[2], poses[1], atol=1e-12)
    np.testing.assert_allclose(got[3], poses[1], atol=1e-12)  # clamped
    yaw_mid = Rotation.from_matrix(got[1, :3, :3]).as_euler("zyx", degrees=True)[0]
    assert yaw_mid == pytest.approx(45.0, abs=1e-9)
    np.testing.assert_allclose(got[1, :3, 3], [1.0, -2.0, 0.5], atol=1e-12)


def test_tum_round_trip():
    t = np.linspace(0, 2, 50)
    traj = Trajectory(t, _truth_pose(t))
    back = Trajectory.from_tum(traj.to_tum())
    np.testing.assert_allclose(back.poses, traj.poses, atol=1e-12)


def test_residual_distortion_against_truth(stream):
    world, t, sensor, ext, traj = stream
    got = unwarp(sensor, t, traj, extrinsic=ext)
    err = np.linalg.norm(got - world, axis=1)
    # 100 Hz knots: interpolation error only, sub-millimetre at 15-25 m
    assert np.max(err) < 1e-3
    # without unwarping (one pose for the whole 3 s sweep) the distortion is metres
    frozen = Trajectory(np.array([0.0]), traj.poses[:1])
    naive = unwarp(sensor, t, frozen, extrinsic=ext)
    assert np.median(np.linalg.norm(naive - world, axis=1)) > 0.3


def test_reference_frame_and_chunks(stream):
    world, t, sensor, ext, traj = stream
    ref = traj.poses[37]
    got = unwarp(sensor[:5000], t[:5000], traj, reference_pose=ref, extrinsic=ext, chunk=777)
    expected = (world[:5000] - ref[:3, 3]) @ ref[:3, :3]
    np.testing.assert_allclose(got, expected, atol=1e-3)


def test_distort_is_inverse(stream):
    world, t, sensor, ext, traj = stream
    back = distort(world, t, traj, extrinsic=ext)
    np.testing.assert_allclose(unwarp(back, t, traj, extrinsic=ext), world, atol=1e-9)


def test_closed_form_slerp_matches_scipy(stream):
    _, t, _, _, traj = stream
    ours = traj.rotation_translation_at(t[:20000])[0]
    ref = traj.slerp_reference(t[:20000])
    ang = (ours * ref.inv()).magnitude()
    assert ang.max() < 1e-9
