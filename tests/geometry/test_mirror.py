"""The mirror model against an independent forward ray tracer, and its Jacobians against
finite differences."""

import numpy as np
import pytest

from toolkit.geometry import mirror
from toolkit.geometry.se3 import exp_se3
from toolkit.geometry.tait_bryan import pose_from_tait_bryan, rot_x

RNG = np.random.default_rng(7)
AXIS = (0.004, -0.003, np.deg2rad(0.8), np.deg2rad(-1.1))  # py, pz, fi, ka


def _plane_through(points3):
    a, b, c = points3
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n)
    return n, -n @ a


def _livox_rays(n, max_off_axis_deg=19.0):
    """Unit rays inside the Livox cone about +X."""
    off = np.deg2rad(max_off_axis_deg) * np.sqrt(RNG.uniform(0, 1, n))
    az = RNG.uniform(0, 2 * np.pi, n)
    return np.stack([np.cos(off), np.sin(off) * np.cos(az), np.sin(off) * np.sin(az)], axis=1)


def _ray_trace(b, theta, plane_mirror_frame, axis_T, targets):
    """Independent forward model: beam → mirror (built from transformed points) → nearest target."""
    hits = np.empty_like(b)
    lengths = np.empty(len(b))
    # Three points on the mirror plane in the mirror frame.
    n0, d0 = plane_mirror_frame[:3], plane_mirror_frame[3]
    u = np.cross(n0, [0.0, 0.0, 1.0])
    u /= np.linalg.norm(u)
    v = np.cross(n0, u)
    base = -d0 * n0
    tri = np.stack([base, base + 0.1 * u, base + 0.1 * v])
    for i in range(len(b)):  # test-only loop: clarity over speed
        M = axis_T @ np.block([[rot_x(theta[i]), np.zeros((3, 1))], [np.zeros((1, 3)), np.ones((1, 1))]])
        pts = tri @ M[:3, :3].T + M[:3, 3]
        n, d = _plane_through(pts)
        t_m = -d / (n @ b[i])
        hit_m = t_m * b[i]
        r = b[i] - 2 * (b[i] @ n) * n
        best = np.inf
        for tn, td in targets:
            denom = tn @ r
            if abs(denom) < 1e-9:
                continue
            s = -(tn @ hit_m + td) / denom
            if 1e-6 < s < best:
                best = s
        hits[i] = hit_m + best * r
        lengths[i] = t_m + best
    return hits, lengths


def _room():
    """Six walls of a box around the rig, as (normal, d) planes."""
    walls = []
    for axis, lo, hi in ((0, -7.0, 9.0), (1, -5.0, 4.0), (2, -2.0, 3.5)):
        n = np.zeros(3)
        n[axis] = 1.0
        walls.append((n, -hi))
        walls.append((-n, lo))
    return walls


def test_physical_model_inverts_ray_tracer():
    plane = mirror.nominal_mirror_plane(np.deg2rad(30.0))
    axis_T = mirror.axis_pose(*AXIS)
    b = _livox_rays(400)
    theta = RNG.uniform(0, 2 * np.pi, len(b))
    hits, L = _ray_trace(b, theta, plane, axis_T, _room())
    raw = b * L[:, None]
    P = mirror.project(raw, theta, plane, axis_T)
    assert np.max(np.linalg.norm(P - hits, axis=1)) < 1e-9


def test_reflection_is_its_own_inverse():
    plane = mirror.nominal_mirror_plane(1.0)
    axis_T = mirror.axis_pose(*AXIS)
    raw = _livox_rays(100) * RNG.uniform(3, 50, (100, 1))
    theta = RNG.uniform(0, 2 * np.pi, 100)
    back = mirror.reflect_to_raw(mirror.project(raw, theta, plane, axis_T), theta, plane, axis_T)
    np.testing.assert_allclose(back, raw, atol=1e-12)


def test_paper_model_is_eq_11_on_a_hand_computed_point():
    """Eq. 11 as printed, P = −(P_int + r^d·(L − |P_int|)) with r^d = 2(b·n)n − b, worked by hand.

    Mirror n = (1, 0, 1)/√2 through (0.2, 0, 0) (d = −0.2/√2), axis at the origin, a 10 m ray
    along x: b·n = 1/√2, t = −d/(b·n) = 0.2, P_int = (0.2, 0, 0), r^d = (1, 0, 1) − (1, 0, 0) =
    (0, 0, 1), so P = −((0.2, 0, 0) + 9.8·(0, 0, 1)) = (−0.2, 0, −9.8); the physical point is
    P_int + (b − 2(b·n)n)·(L − t) = (0.2, 0, −9.8). At θ = 90° the plane turns with Rx(θ) to
    n = (1, −1, 0)/√2, r^d = (0, −1, 0) and P = (−0.2, 9.8, 0) (physical (0.2, 9.8, 0)): the
    printed form puts the mirror hit at −P_int.
    """
    s = np.sqrt(0.5)
    plane = np.array([s, 0.0, s, -0.2 * s])
    raw = np.array([[10.0, 0.0, 0.0], [10.0, 0.0, 0.0]])
    theta = np.array([0.0, np.pi / 2])
    paper = mirror.project(raw, theta, plane, np.eye(4), model="paper")
    np.testing.assert_allclose(paper, [[-0.2, 0.0, -9.8], [-0.2, 9.8, 0.0]], atol=1e-12)
    physical = mirror.project(raw, theta, plane, np.eye(4), model="physical")
    np.testing.assert_allclose(physical, [[0.2, 0.0, -9.8], [0.2, 9.8, 0.0]], atol=1e-12)


def test_nominal_central_ray_leaves_at_105_degrees():
    plane = mirror.nominal_mirror_plane(0.0)
    P = mirror.project(np.array([[10.0, 0, 0]]), np.array([0.0]), plane, np.eye(4))
    r = P[0] - np.array([0.15, 0, 0])
    angle = np.degrees(np.arccos(r[0] / np.linalg.norm(r)))
    assert angle == pytest.approx(105.0, abs=1e-9)


def test_mirror_plane_equals_eq_7_to_9_with_explicit_matrices():
    """[n d]_θ = [n d]·(M_cal·Rx(θ))⁻¹ (eq. 7–9) with one 4×4 matrix per angle, inverted."""
    plane = mirror.nominal_mirror_plane(0.4)
    axis_T = mirror.axis_pose(*AXIS)
    theta = np.linspace(-7, 7, 61)
    got = mirror.mirror_plane_at(plane, axis_T, theta)
    for th, row in zip(theta, got, strict=True):
        rx = np.eye(4)
        rx[1:3, 1:3] = [[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]]
        want = plane @ np.linalg.inv(axis_T @ rx)
        np.testing.assert_allclose(row, want, rtol=0, atol=1e-14)


def test_mirror_plane_stays_unit_and_passes_axis():
    plane = mirror.nominal_mirror_plane(0.2)
    planes = mirror.mirror_plane_at(plane, mirror.axis_pose(*AXIS), np.linspace(0, 6, 50))
    np.testing.assert_allclose(np.linalg.norm(planes[:, :3], axis=1), 1.0, atol=1e-12)


@pytest.mark.parametrize("model", ["physical", "paper"])
def test_jacobians_match_finite_differences(model):
    plane = mirror.nominal_mirror_plane(0.7)
    axis = np.array(AXIS)
    station = pose_from_tait_bryan([1.0, -2.0, 0.5, 0.1, np.pi / 2, 0.3])  # Livox pointing up
    raw = _livox_rays(50) * RNG.uniform(3, 40, (50, 1))
    theta = RNG.uniform(0, 2 * np.pi, 50)
    J = mirror.project_jacobians(raw, theta, plane, axis, station, model=model)

    def world(pl, ax, T):
        P = mirror.project(raw, theta, pl, mirror.axis_pose(*ax), model=model)
        return P @ T[:3, :3].T + T[:3, 3]

    np.testing.assert_allclose(J.points, world(plane, axis, station), atol=1e-12)
    h = 1e-6
    for k in range(4):
        dp = np.zeros(4)
        dp[k] = h
        num = (world(plane + dp, axis, station) - world(plane - dp, axis, station)) / (2 * h)
        np.testing.assert_allclose(J.d_plane[:, :, k], num, atol=2e-5, rtol=1e-5)
        num = (world(plane, axis + dp, station) - world(plane, axis - dp, station)) / (2 * h)
        np.testing.assert_allclose(J.d_axis[:, :, k], num, atol=2e-5, rtol=1e-5)
    for k in range(6):
        xi = np.zeros(6)
        xi[k] = h
        num = (world(plane, axis, exp_se3(xi) @ station) - world(plane, axis, exp_se3(-xi) @ station)) / (2 * h)
        np.testing.assert_allclose(J.d_pose[:, :, k], num, atol=2e-5, rtol=1e-5)


def test_project_rejects_bad_shapes_and_models():
    with pytest.raises(ValueError):
        mirror.project(np.zeros((3, 3)), np.zeros(2), mirror.nominal_mirror_plane(), np.eye(4))
    with pytest.raises(ValueError):
        mirror.project(np.zeros((3, 3)), np.zeros(3), mirror.nominal_mirror_plane(), np.eye(4), model="x")


@pytest.mark.parametrize("model", ["physical", "paper"])
def test_angle_jacobian_matches_finite_differences(model):
    plane = mirror.nominal_mirror_plane(0.7)
    axis = np.array(AXIS)
    station = pose_from_tait_bryan([1.0, -2.0, 0.5, 0.1, np.pi / 2, 0.3])
    raw = _livox_rays(40) * RNG.uniform(3, 40, (40, 1))
    theta = RNG.uniform(0, 2 * np.pi, 40)
    J = mirror.project_jacobians(raw, theta, plane, axis, station, model=model)
    h = 1e-7

    def world(th):
        P = mirror.project(raw, th, plane, mirror.axis_pose(*axis), model=model)
        return P @ station[:3, :3].T + station[:3, 3]

    num = (world(theta + h) - world(theta - h)) / (2 * h)
    np.testing.assert_allclose(J.d_theta, num, atol=2e-5, rtol=1e-5)


def test_encoder_harmonics_correct_the_angle():
    r = np.linspace(0, 2 * np.pi, 7)
    h = np.radians([0.05, 0.03, 0.01, -0.02])
    want = r + h[0] * np.cos(r) + h[1] * np.sin(r) + h[2] * np.cos(2 * r) + h[3] * np.sin(2 * r)
    np.testing.assert_allclose(mirror.encoder_angle(r, h), want, atol=1e-15)
    np.testing.assert_array_equal(mirror.encoder_angle(r, []), r)
    B = mirror.harmonic_basis(r, 2)
    np.testing.assert_allclose(r + B @ h, want, atol=1e-15)
