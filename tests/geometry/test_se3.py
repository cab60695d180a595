"""SE(3)/so(3) maps and plane transforms, checked against SciPy and by invariants."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from toolkit.geometry.plane import fit_plane_pca, point_plane_distance, transform_plane
from toolkit.geometry.se3 import exp_se3, exp_so3, invert_pose, log_se3, log_so3, transform_points

vec = st.lists(st.floats(-3.0, 3.0, allow_nan=False), min_size=3, max_size=3)


@settings(max_examples=200, deadline=None)
@given(vec)
def test_exp_so3_matches_scipy_and_log_inverts(w):
    w = np.array(w)
    R = exp_so3(w)
    np.testing.assert_allclose(R, Rotation.from_rotvec(w).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(exp_so3(log_so3(R)), R, atol=1e-9)


def test_log_so3_near_pi():
    w = np.array([0.0, 1.0, 1.0]) / np.sqrt(2) * (np.pi - 1e-9)
    np.testing.assert_allclose(exp_so3(log_so3(exp_so3(w))), exp_so3(w), atol=1e-8)


def test_log_so3_is_exact_on_both_sides_of_pi():
    """Angles within 1e-9 … 0.1 rad of π, where arccos and vee / (2 sin θ) lose digits: the
    rotation vector equals SciPy's and maps back to R to rounding (an arccos log was 4e-9 off at
    w = (0, 3, 0.934), |w| 3e-4 past π)."""
    rng = np.random.default_rng(7)
    axes = rng.normal(size=(3000, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    offsets = rng.choice([-1, 1], 3000) * 10.0 ** rng.uniform(-9, -1, 3000)
    for w in np.vstack([axes * (np.pi + offsets)[:, None], [[0.0, 3.0, 0.93359375]]]):
        R = exp_so3(w)
        got = log_so3(R)
        np.testing.assert_allclose(exp_so3(got), R, atol=1e-12)
        ref = Rotation.from_matrix(R).as_rotvec()
        if np.pi - np.linalg.norm(ref) > 1e-7:  # at π itself ±axis are the same rotation
            np.testing.assert_allclose(got, ref, atol=1e-11)


@settings(max_examples=100, deadline=None)
@given(vec, vec)
def test_se3_round_trip(v, w):
    xi = np.array(v + w)
    T = exp_se3(xi)
    np.testing.assert_allclose(exp_se3(log_se3(T)), T, atol=1e-9)
    np.testing.assert_allclose(invert_pose(T) @ T, np.eye(4), atol=1e-12)


def test_transform_plane_moves_points_with_it():
    rng = np.random.default_rng(1)
    n = rng.normal(size=3)
    n /= np.linalg.norm(n)
    plane = np.append(n, 0.7)
    u = np.cross(n, [1.0, 0, 0])
    pts = -0.7 * n + rng.normal(size=(20, 1)) * u
    M = exp_se3(rng.normal(size=6))
    moved = transform_points(M, pts)
    np.testing.assert_allclose(point_plane_distance(moved, transform_plane(plane, M)), 0.0, atol=1e-12)


def test_fit_plane_pca_recovers_plane():
    rng = np.random.default_rng(2)
    P = np.c_[rng.uniform(-1, 1, (500, 2)), 0.3 + rng.normal(0, 1e-3, 500)]
    n, d, w = fit_plane_pca(P)
    assert abs(abs(n[2]) - 1) < 1e-4 and abs(abs(d) - 0.3) < 1e-3 and w[0] < w[1]
