"""Manifold updates: unit plane normal, left se(3) poses; reduced Jacobians match retractions."""

from __future__ import annotations

import numpy as np

from toolkit.calibration.parameters import MirrorParams, retract_pose, tangent_basis
from toolkit.geometry.mirror import nominal_mirror_plane, project, project_jacobians
from toolkit.geometry.se3 import transform_points
from toolkit.geometry.tait_bryan import pose_from_tait_bryan


def test_tangent_basis_orthonormal():
    for n in (np.array([1.0, 0, 0]), np.array([-0.79, 0.28, -0.54]) / np.linalg.norm([-0.79, 0.28, -0.54])):
        B = tangent_basis(n)
        np.testing.assert_allclose(B.T @ B, np.eye(2), atol=1e-12)
        np.testing.assert_allclose(B.T @ n, 0, atol=1e-12)


def test_retract_keeps_unit_normal_and_fd_matches_reduced_jacobian():
    rng = np.random.default_rng(3)
    params = MirrorParams(nominal_mirror_plane(1.1), [0.002, -0.001, 0.004, -0.003])
    pose = pose_from_tait_bryan([3, 2, 1, 0.02, -np.pi / 2, 0.01])
    raw = rng.normal(size=(20, 3)) * 2 + np.array([8.0, 0, 0])
    theta = rng.uniform(0, 2 * np.pi, 20)
    for model in ("physical", "paper"):
        jac = project_jacobians(raw, theta, params.plane, params.axis, pose, model)
        J = params.reduce_jacobians(jac.d_plane, jac.d_axis)

        def world(p, T=pose, m=model):
            return transform_points(T, project(raw, theta, p.plane, p.axis_T, m))

        W0 = world(params)
        for k in range(7):
            d = np.zeros(7)
            d[k] = 1e-7
            p = params.retract(d)
            assert abs(np.linalg.norm(p.plane[:3]) - 1) < 1e-12
            np.testing.assert_allclose((world(p) - W0) / 1e-7, J[:, :, k], atol=2e-5 * max(1, np.abs(J).max()))
        for k in range(6):
            xi = np.zeros(6)
            xi[k] = 1e-7
            np.testing.assert_allclose((world(params, retract_pose(pose, xi)) - W0) / 1e-7, jac.d_pose[:, :, k],
                                       atol=1e-4)


def test_full_from_reduced_maps_tangent_steps():
    params = MirrorParams(nominal_mirror_plane(0.4), [0, 0, 0, 0])
    G = params.full_from_reduced()
    d = np.array([1e-6, -2e-6, 3e-6, 1e-6, 0, 2e-6, 0])
    p = params.retract(d)
    full = np.concatenate([p.plane, p.axis]) - np.concatenate([params.plane, params.axis])
    np.testing.assert_allclose(full, G @ d, atol=1e-11)
