"""Property tests of the geometry core: Tait-Bryan, plane transforms, mirror reflection."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from toolkit.geometry.mirror import axis_pose, mirror_plane_at, nominal_mirror_plane, project
from toolkit.geometry.plane import point_plane_distance, transform_plane
from toolkit.geometry.se3 import exp_so3, log_so3, make_pose, transform_points
from toolkit.geometry.tait_bryan import pose_from_tait_bryan, rot_x, rot_y, rot_z, tait_bryan_from_pose

angle = st.floats(-np.pi, np.pi, allow_nan=False)
coord = st.floats(-100.0, 100.0, allow_nan=False)
SETTINGS = settings(max_examples=150, deadline=None, derandomize=True, database=None)


def _rotation(om: float, fi: float, ka: float) -> np.ndarray:
    """Independent R = Rx(om)·Ry(fi)·Rz(ka) from the elementary matrices written out here."""
    co, so, cf, sf, ck, sk = np.cos(om), np.sin(om), np.cos(fi), np.sin(fi), np.cos(ka), np.sin(ka)
    rx = np.array([[1, 0, 0], [0, co, -so], [0, so, co]])
    ry = np.array([[cf, 0, sf], [0, 1, 0], [-sf, 0, cf]])
    rz = np.array([[ck, -sk, 0], [sk, ck, 0], [0, 0, 1]])
    return rx @ ry @ rz


@SETTINGS
@given(coord, coord, coord, angle, st.floats(-np.pi / 2, np.pi / 2), angle)
def test_tait_bryan_convention_and_round_trip(px, py, pz, om, fi, ka):
    T = pose_from_tait_bryan([px, py, pz, om, fi, ka])
    np.testing.assert_allclose(T[:3, :3], _rotation(om, fi, ka), atol=1e-12)
    np.testing.assert_allclose(T[:3, :3], rot_x(om) @ rot_y(fi) @ rot_z(ka), atol=1e-12)
    np.testing.assert_array_equal(T[3], [0, 0, 0, 1])
    tb = tait_bryan_from_pose(T)
    assert -np.pi / 2 <= tb[4] <= np.pi / 2
    np.testing.assert_allclose(pose_from_tait_bryan(tb), T, atol=1e-9)  # same pose back
    np.testing.assert_allclose(tb[:3], [px, py, pz], atol=0)


@SETTINGS
@given(angle, st.sampled_from([np.pi / 2, -np.pi / 2]), angle)
def test_tait_bryan_gimbal_lock_exact(om, fi, ka):
    T = pose_from_tait_bryan([1.0, -2.0, 3.0, om, fi, ka])
    tb = tait_bryan_from_pose(T)
    assert tb[4] == fi
    np.testing.assert_allclose(pose_from_tait_bryan(tb), T, atol=1e-12)


@SETTINGS
@given(angle, st.floats(-1e-7, 1e-7), angle, st.sampled_from([1.0, -1.0]))
def test_tait_bryan_near_gimbal_lock(om, eps, ka, sign):
    fi = sign * (np.pi / 2 - abs(eps))
    T = pose_from_tait_bryan([0.0, 0.0, 0.0, om, fi, ka])
    np.testing.assert_allclose(pose_from_tait_bryan(tait_bryan_from_pose(T)), T, atol=1e-6)


@st.composite
def rigid(draw):
    w = np.array([draw(st.floats(-3.0, 3.0)) for _ in range(3)])
    t = np.array([draw(coord) for _ in range(3)])
    return make_pose(exp_so3(w), t)


@st.composite
def unit_plane(draw):
    v = np.array([draw(st.floats(-1, 1)) for _ in range(3)])
    if np.linalg.norm(v) < 1e-3:
        v = np.array([0.0, 0.0, 1.0])
    return np.concatenate([v / np.linalg.norm(v), [draw(coord)]])


@SETTINGS
@given(rigid(), rigid(), unit_plane(), st.integers(0, 2**32 - 1))
def test_plane_transform_properties(M1, M2, plane, seed):
    rng = np.random.default_rng(seed)
    # points on the plane: foot of the origin plus in-plane offsets
    n, d = plane[:3], plane[3]
    u = np.cross(n, [1.0, 0, 0] if abs(n[0]) < 0.9 else [0, 1.0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    ab = rng.uniform(-50, 50, size=(20, 2))
    P = -d * n + ab[:, :1] * u + ab[:, 1:] * v
    p1 = transform_plane(plane, M1)
    assert abs(np.linalg.norm(p1[:3]) - 1) < 1e-12  # rigid motion keeps a unit normal
    np.testing.assert_allclose(point_plane_distance(transform_points(M1, P), p1), 0, atol=1e-9)
    # composition: moving by M1 then M2 is moving by M2·M1; identity leaves the plane alone
    np.testing.assert_allclose(transform_plane(transform_plane(plane, M1), M2), transform_plane(plane, M2 @ M1),
                               atol=1e-9)  # fmt: skip
    np.testing.assert_allclose(transform_plane(plane, np.eye(4)), plane, atol=0)
    # signed distances of arbitrary points are preserved by a rigid motion
    Q = rng.uniform(-50, 50, size=(20, 3))
    np.testing.assert_allclose(point_plane_distance(transform_points(M1, Q), p1), point_plane_distance(Q, plane),
                               atol=1e-9)  # fmt: skip


@SETTINGS
@given(st.floats(0, 2 * np.pi), st.floats(-0.05, 0.05), st.floats(-0.05, 0.05), st.floats(-0.05, 0.05),
       st.floats(-0.05, 0.05), st.floats(0, 2 * np.pi), st.integers(0, 2**32 - 1))  # fmt: skip
def test_mirror_reflection_invariants(az, py, pz, fi, ka, theta0, seed):
    rng = np.random.default_rng(seed)
    plane = nominal_mirror_plane(az)
    A = axis_pose(py, pz, fi, ka)
    n_pts = 64
    theta = np.full(n_pts, theta0)
    p = rng.uniform(-20, 20, size=(n_pts, 3))
    q = project(p, theta, plane, A)
    pl = mirror_plane_at(plane, A, theta)
    # reflection: same distance to the mirror, opposite side
    np.testing.assert_allclose(np.einsum("ij,ij->i", pl[:, :3], q) + pl[:, 3],
                               -(np.einsum("ij,ij->i", pl[:, :3], p) + pl[:, 3]), atol=1e-9)  # fmt: skip
    # involution: reflecting twice gives the raw point back
    np.testing.assert_allclose(project(q, theta, plane, A), p, atol=1e-9)
    # isometry: pairwise distances kept; orientation reversed (det of the linear part = -1)
    np.testing.assert_allclose(
        np.linalg.norm(q[1:] - q[0], axis=1), np.linalg.norm(p[1:] - p[0], axis=1), atol=1e-9
    )
    lin = np.column_stack([project(e[None], theta[:1], plane, A)[0] - project(np.zeros((1, 3)), theta[:1], plane, A)[0]
                           for e in np.eye(3)])  # fmt: skip
    assert abs(np.linalg.det(lin) + 1) < 1e-9
    # points on the mirror stay put
    foot = p - (np.einsum("ij,ij->i", pl[:, :3], p) + pl[:, 3])[:, None] * pl[:, :3]
    np.testing.assert_allclose(project(foot, theta, plane, A), foot, atol=1e-9)
    # the mirror plane turns with θ about the axis: its normal keeps its angle to the axis direction
    axis_dir = A[:3, :3] @ [1.0, 0, 0]
    pl2 = mirror_plane_at(plane, A, theta + 1.0)
    np.testing.assert_allclose(pl2[:, :3] @ axis_dir, pl[:, :3] @ axis_dir, atol=1e-12)


@SETTINGS
@given(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0), st.floats(-3.0, 3.0))
def test_so3_exp_log_round_trip(a, b, c):
    w = np.array([a, b, c])
    if np.linalg.norm(w) >= np.pi - 1e-6:
        w = w / np.linalg.norm(w) * (np.pi - 1e-3)
    R = exp_so3(w)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(log_so3(R), w, atol=1e-8)
