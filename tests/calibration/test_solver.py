"""Sparse arrowhead normal equations equal the dense JᵀWJ; GN solves a linear problem exactly."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from toolkit.calibration.linearise import Pairs, linearise
from toolkit.calibration.parameters import N_CALIB, MirrorParams
from toolkit.calibration.solver import assemble, solve_step
from toolkit.geometry.mirror import nominal_mirror_plane, project_jacobians
from toolkit.geometry.tait_bryan import pose_from_tait_bryan


def _station(rng, pose, n=200, normals=True):
    raw = rng.normal(size=(n, 3)) * 2 + np.array([8.0, 0, 0])
    theta = rng.uniform(0, 2 * np.pi, n)
    target = rng.normal(size=(n, 3)) * 5
    m = rng.normal(size=(n, 3))
    m /= np.linalg.norm(m, axis=1, keepdims=True)
    return Pairs(raw, theta, target, m if normals else None)


def test_sparse_blocks_match_dense_jacobian():
    rng = np.random.default_rng(0)
    params = MirrorParams(nominal_mirror_plane(0.3), [0.001, 0.002, 0.003, -0.002])
    poses = [pose_from_tait_bryan([1, 2, 1, 0.1, -1.5, 0.2]), pose_from_tait_bryan([-3, 0, 1, 0, -1.6, 0])]
    for normals in (True, False):
        pairs = [_station(rng, T, normals=normals) for T in poses]
        blocks = [linearise(p, params, T, "physical", "none", 1.0) for p, T in zip(pairs, poses, strict=True)]
        ne = assemble(blocks)
        assert sp.issparse(ne.H) and ne.H.shape == (N_CALIB + 12, N_CALIB + 12)
        # dense reference: stack the full Jacobian
        rows, res = [], []
        for i, (p, T) in enumerate(zip(pairs, poses, strict=True)):
            jac = project_jacobians(p.raw, p.theta, params.plane, params.axis, T, "physical")
            Jc = params.reduce_jacobians(jac.d_plane, jac.d_axis)
            full = np.zeros((len(p.raw), 3, N_CALIB + 12))
            full[:, :, :N_CALIB] = Jc
            full[:, :, N_CALIB + 6 * i: N_CALIB + 6 * (i + 1)] = jac.d_pose
            r = jac.points - p.target
            if normals:
                full = np.einsum("ij,ijk->ik", p.normal, full)
                r = np.einsum("ij,ij->i", p.normal, r)
            rows.append(full.reshape(-1, N_CALIB + 12))
            res.append(r.reshape(-1))
        J, r = np.vstack(rows), np.concatenate(res)
        np.testing.assert_allclose(ne.H.toarray(), J.T @ J, rtol=1e-10, atol=1e-8)
        np.testing.assert_allclose(ne.g, J.T @ r, rtol=1e-10, atol=1e-8)
        # the GN step is the least-squares solution of J δ = −r
        delta = solve_step(ne, 0.0)
        np.testing.assert_allclose(delta, np.linalg.lstsq(J, -r, rcond=None)[0], rtol=1e-5, atol=1e-9)
        # station-station blocks are zero (arrowhead structure)
        assert np.all(ne.H.toarray()[N_CALIB:N_CALIB + 6, N_CALIB + 6:] == 0)


def test_pose_only_and_masked_systems():
    rng = np.random.default_rng(1)
    params = MirrorParams(nominal_mirror_plane(0.3), [0, 0, 0, 0])
    T = pose_from_tait_bryan([1, 2, 1, 0.1, -1.5, 0.2])
    b = linearise(_station(rng, T), params, T, "physical", "cauchy", 0.5)
    ne = assemble([b], calib_free=False)
    assert ne.H.shape == (6, 6) and not ne.calib_free
    calib, poses = ne.split(solve_step(ne))
    assert calib is None and poses[0].shape == (6,)
    mask = np.array([1, 1, 1, 0, 0, 0, 0], bool)
    ne = assemble([b], calib_free=mask)
    assert ne.H.shape == (9, 9)
    calib, _ = ne.split(solve_step(ne))
    assert calib.shape == (7,) and np.all(calib[3:] == 0) and np.any(calib[:3] != 0)
    np.testing.assert_allclose(ne.H.toarray()[:3, :3], b.H_cc[:3, :3])
    cov = ne.covariance()
    np.testing.assert_allclose(cov, cov.T, atol=1e-15)
    assert np.all(np.linalg.eigvalsh(cov) > 0)


@pytest.mark.slow
def test_covariance_matches_monte_carlo_spread():
    """σ²·H⁻¹ predicts the spread of the solution under point-to-plane noise (eq. 13 linearised)."""
    from toolkit.geometry.mirror import project_jacobians as pj

    rng = np.random.default_rng(7)
    params = MirrorParams(nominal_mirror_plane(0.8), [0.001, -0.002, 0.003, 0.001])
    poses = [pose_from_tait_bryan([1, 2, 1, 0.1, -1.5, 0.2]), pose_from_tait_bryan([-3, 0, 1, 0, -1.6, 0])]
    base = []
    for T in poses:
        p = _station(rng, T, n=400)
        W = pj(p.raw, p.theta, params.plane, params.axis, T, "physical").points
        base.append((p, W))
    sigma = 0.01
    steps, predicted = [], None
    for _ in range(150):
        blocks = []
        for (p, W), T in zip(base, poses, strict=True):
            noisy = Pairs(p.raw, p.theta, W + sigma * rng.normal(size=(len(W), 1)) * p.normal, p.normal)
            blocks.append(linearise(noisy, params, T, "physical", "none", 1.0))
        ne = assemble(blocks)
        steps.append(solve_step(ne))
        if predicted is None:
            predicted = ne.covariance()
            assert abs(ne.sigma2() / sigma**2 - 1) < 0.15
    empirical = np.cov(np.array(steps).T)
    ratio = np.diag(empirical) / np.diag(predicted)
    assert np.all((ratio > 0.6) & (ratio < 1.5)), ratio  # 150 draws: ±12 % per variance (1σ)
