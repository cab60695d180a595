"""Tait-Bryan poses: round trips (property-based), including the fi = ±90° gimbal lock."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from toolkit.geometry.se3 import exp_so3
from toolkit.geometry.tait_bryan import pose_from_tait_bryan, rot_x, rot_y, rot_z, tait_bryan_from_pose

angle = st.floats(-np.pi, np.pi, allow_nan=False)
coord = st.floats(-1e3, 1e3, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(coord, coord, coord, angle, st.floats(-np.pi / 2, np.pi / 2), angle)
def test_matrix_round_trip(px, py, pz, om, fi, ka):
    T = pose_from_tait_bryan([px, py, pz, om, fi, ka])
    T2 = pose_from_tait_bryan(tait_bryan_from_pose(T))
    np.testing.assert_allclose(T2, T, atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(angle, st.floats(-1.5, 1.5), angle)
def test_angles_round_trip_away_from_lock(om, fi, ka):
    tb = tait_bryan_from_pose(pose_from_tait_bryan([0, 0, 0, om, fi, ka]))
    np.testing.assert_allclose(tb[3:], [om, fi, ka], atol=1e-8)


@settings(max_examples=100, deadline=None)
@given(angle, angle, st.sampled_from([np.pi / 2, -np.pi / 2]))
def test_gimbal_lock_keeps_the_rotation(om, ka, fi):
    T = pose_from_tait_bryan([0, 0, 0, om, fi, ka])
    tb = tait_bryan_from_pose(T)
    assert abs(abs(tb[4]) - np.pi / 2) < 1e-12 and tb[5] == 0.0
    np.testing.assert_allclose(pose_from_tait_bryan(tb), T, atol=1e-9)


def test_convention_is_x_then_y_then_z():
    om, fi, ka = 0.1, -0.4, 0.9
    R = pose_from_tait_bryan([0, 0, 0, om, fi, ka])[:3, :3]
    np.testing.assert_allclose(R, rot_x(om) @ rot_y(fi) @ rot_z(ka), atol=1e-15)
    np.testing.assert_allclose(rot_z(ka), exp_so3(np.array([0, 0, ka])), atol=1e-15)
