"""NDT candidate factors (Open3D registration_ndt), graded against the truth relative pose."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from toolkit.mapping.ndt import NdtOptions, adjoint, match_ndt
from toolkit.mapping.submaps import SubmapBuilder


@pytest.fixture(scope="module")
def truth_submaps(synthetic_run):
    run = synthetic_run
    b = SubmapBuilder(run.truth, 1.5, run.extrinsic, voxel_m=0.05)
    b.add(run.points[:600_000], run.t[:600_000])
    return b.finish()


def _err(T_est, T_true):
    E = np.linalg.inv(T_true) @ T_est
    return np.linalg.norm(E[:3, 3]), np.degrees(np.linalg.norm(Rotation.from_matrix(E[:3, :3]).as_rotvec()))


@pytest.mark.slow
def test_ndt_recovers_relative_pose(truth_submaps):
    opts = NdtOptions()
    subs = truth_submaps
    for i in (0, 2):
        truth = np.linalg.inv(subs[i].pose) @ subs[i + 1].pose
        init = truth.copy()
        init[:3, :3] = Rotation.from_euler("zyx", [2.0, 0.5, -0.5], degrees=True).as_matrix() @ init[:3, :3]
        init[:3, 3] += [0.25, -0.15, 0.05]
        m = match_ndt(subs[i].cloud(opts.target_downsample_m), subs[i + 1].cloud(opts.source_downsample_m),
                      init, opts, i=i, j=i + 1)
        assert m.accepted and m.converged and m.reason == "ok"
        dt, dr = _err(m.transformation, truth)
        assert dt < 0.01 and dr < 0.05
        assert np.all(np.linalg.eigvalsh(m.information) > 0)
        s = m.summary()
        assert s["accepted"] and s["correction_m"] == pytest.approx(0.3, abs=0.05)


@pytest.mark.slow
def test_ndt_rejects_wrong_candidate(truth_submaps):
    opts = NdtOptions()
    subs = truth_submaps
    truth = np.linalg.inv(subs[0].pose) @ subs[1].pose
    init = truth.copy()
    init[:3, 3] += [6.0, 4.0, 0.0]  # far outside the basin
    init[:3, :3] = Rotation.from_euler("z", 40, degrees=True).as_matrix() @ init[:3, :3]
    m = match_ndt(subs[0].cloud(opts.target_downsample_m), subs[1].cloud(opts.source_downsample_m), init, opts)
    dt, _ = _err(m.transformation, truth)
    assert not m.accepted
    assert m.reason != "ok"
    assert dt > 0.05 or not m.converged
    assert np.all(m.information == 0)


def test_adjoint_maps_right_to_left_perturbation():
    rng = np.random.default_rng(1)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
    T[:3, 3] = rng.normal(size=3)
    xi = 1e-6 * rng.normal(size=6)  # (rot, trans)

    def exp(x):
        M = np.eye(4)
        M[:3, :3] = Rotation.from_rotvec(x[:3]).as_matrix()
        M[:3, 3] = x[3:]
        return M

    right = T @ exp(xi)
    left = exp(adjoint(T) @ xi) @ T
    np.testing.assert_allclose(right, left, atol=1e-11)
