"""APE/RPE through evo against an independent Umeyama alignment and relative-pose errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from toolkit.errors import InputError
from toolkit.evaluation.trajectory import evaluate_trajectory
from toolkit.io.trajectory import Trajectory


def _truth(n=400):
    t = np.arange(n) * 0.1
    a = t / 8.0
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 0, 3] = 20 * np.cos(a)
    poses[:, 1, 3] = 12 * np.sin(a)
    poses[:, 2, 3] = 0.5 * np.sin(3 * a)
    poses[:, :3, :3] = Rotation.from_euler("z", (a + np.pi / 2)[:, None]).as_matrix()
    return Trajectory(t, poses)


def _estimate(truth, T, scale=1.0, noise=0.05, seed=0):
    rng = np.random.default_rng(seed)
    p = truth.poses.copy()
    p[:, :3, 3] += rng.normal(0, noise, (len(truth), 3))
    p[:, :3, :3] = p[:, :3, :3] @ Rotation.from_rotvec(rng.normal(0, 0.01, (len(truth), 3))).as_matrix()
    # The estimate lives in another frame, possibly scaled: x_est = T^-1 (x_true) / scale.
    Ti = np.linalg.inv(T)
    out = np.einsum("ij,njk->nik", Ti, p)
    out[:, :3, 3] /= scale
    return Trajectory(truth.t + 1e-4, out), p


def _umeyama(src, dst, with_scale):
    """Independent Umeyama (1991) closed form."""
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    cov = xd.T @ xs / len(src)
    U, D, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1
    R = U @ S @ Vt
    s = np.trace(np.diag(D) @ S) / (xs**2).sum(1).mean() if with_scale else 1.0
    return R, mu_d - s * R @ mu_s, s


T_FRAME = np.eye(4)
T_FRAME[:3, :3] = Rotation.from_euler("xyz", [0.1, -0.2, 1.0]).as_matrix()
T_FRAME[:3, 3] = [100.0, -50.0, 3.0]


@pytest.mark.parametrize("align,scale", [("se3", 1.0), ("sim3", 1.7)])
def test_ape_equals_independent_alignment(align, scale):
    truth = _truth()
    est, noisy = _estimate(truth, T_FRAME, scale)
    res = evaluate_trajectory(truth, est, align=align, max_diff=0.01)
    assert res.n_matched == len(truth)
    R, t, s = _umeyama(est.positions, truth.positions, align == "sim3")
    aligned = (s * (R @ est.positions.T)).T + t
    err = np.linalg.norm(aligned - truth.positions, axis=1)
    np.testing.assert_allclose(res.ape.errors, err, atol=1e-9)
    assert res.ape.statistics["rmse"] == pytest.approx(np.sqrt(np.mean(err**2)), abs=1e-9)
    assert res.scale == pytest.approx(s, rel=1e-9)
    # Truth: the noise level (3-D, sigma 5 cm per axis) and the frame/scale are recovered.
    assert res.ape.statistics["rmse"] == pytest.approx(0.05 * np.sqrt(3), rel=0.15)
    if align == "sim3":
        assert res.scale == pytest.approx(scale, rel=0.01)
    np.testing.assert_allclose(res.alignment_matrix[:3, 3], T_FRAME[:3, 3], atol=0.5)


def test_rpe_frames_equals_relative_pose_errors():
    truth = _truth(200)
    est, _ = _estimate(truth, T_FRAME, 1.0, seed=3)
    res = evaluate_trajectory(truth, est, align="se3", rpe_delta=1, rpe_unit="frames")
    Q, P = truth.poses, res.estimate_aligned.poses
    rel = lambda A, B: np.linalg.inv(A) @ B  # noqa: E731
    E = [rel(rel(Q[i], Q[i + 1]), rel(P[i], P[i + 1])) for i in range(len(Q) - 1)]
    err = np.array([np.linalg.norm(e[:3, 3]) for e in E])
    np.testing.assert_allclose(res.rpe.errors, err, atol=1e-9)
    assert res.rpe.timestamps.shape == err.shape
    # Unaligned: the frame offset dominates the APE.
    raw = evaluate_trajectory(truth, est, align="none")
    assert raw.ape.statistics["rmse"] > 50
    # Origin alignment makes the first poses coincide.
    org = evaluate_trajectory(truth, est, align="origin")
    assert org.ape.errors[0] < 0.2


@pytest.mark.slow
def test_rotation_relation_and_save(tmp_path):
    truth = _truth(150)
    est, _ = _estimate(truth, T_FRAME, seed=4)
    res = evaluate_trajectory(truth, est, relation="rot_deg", rpe_delta=2.0, rpe_unit="m")
    assert res.ape.unit == "deg"
    assert 0.5 < res.ape.statistics["mean"] < 2.0  # sigma 0.01 rad per axis ≈ 0.9° mean
    res.save(tmp_path)
    js = json.loads((tmp_path / "trajectory.json").read_text())
    assert js["ape"]["rmse"] == pytest.approx(res.ape.statistics["rmse"]) and js["alignment"] == "se3"
    for f in ("trajectory_errors.csv", "ape.csv", "rpe.csv", "trajectory_xy.png", "trajectory_xy.svg",
              "ape.png", "rpe.svg"):
        assert (tmp_path / f).exists(), f


def test_bad_inputs():
    truth = _truth(50)
    est, _ = _estimate(truth, T_FRAME)
    with pytest.raises(InputError, match="alignment"):
        evaluate_trajectory(truth, est, align="sim4")
    far = Trajectory(est.t + 1000.0, est.poses)
    with pytest.raises(InputError):
        evaluate_trajectory(truth, far)


def _line(n=200, v=(1.0, 0.0, 0.0)):
    t = np.arange(n) * 0.1
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, 3] = np.outer(t, v)
    return Trajectory(t, poses)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["straight", "identical", "stationary"])
@pytest.mark.parametrize("align", ["se3", "sim3"])
def test_degenerate_paths_fall_back_to_origin_alignment(kind, align, tmp_path):
    ref = _line(v=(0.0, 0.0, 0.0)) if kind == "stationary" else _line()
    est = Trajectory(ref.t.copy(), ref.poses.copy())
    if kind != "identical":  # the estimate in another frame, with a known offset of 2 cm in y
        est.poses[:, :3, 3] += [0.0, 0.02, 0.0]
        est.poses = np.einsum("ij,njk->nik", np.linalg.inv(T_FRAME), est.poses)
    res = evaluate_trajectory(ref, est, align=align, reference_name="ref.tum", estimate_name="est.tum")
    assert res.alignment == "origin" and res.settings["alignment_requested"] == align
    assert any("undetermined" in w for w in res.warnings)
    # origin alignment maps the first estimate pose onto the first reference pose: the constant
    # offset vanishes, so the APE is ~0 whatever the frame
    assert res.ape.statistics["rmse"] < 1e-6
    if kind == "stationary":  # nothing moves 1 m: RPE over consecutive frames, said so
        assert res.settings["rpe_unit"] == "frames" and any("consecutive" in w for w in res.warnings)
    res.save(tmp_path)
    js = json.loads((tmp_path / "trajectory.json").read_text())
    assert js["alignment"] == "origin" and js["warnings"] == res.warnings
    assert js["reference"] == "ref.tum" and js["estimate"] == "est.tum"


def test_shared_timestamps_refused_for_every_alignment():
    truth = _truth(50)
    est, _ = _estimate(truth, T_FRAME)
    est.t[10] = est.t[11]
    for align in ("none", "se3", "origin"):
        with pytest.raises(InputError, match=r"estimate e\.tum: 2 poses share one timestamp"):
            evaluate_trajectory(truth, est, align=align, estimate_name="e.tum")
    ref = Trajectory(np.r_[truth.t[:1], truth.t[:-1]], truth.poses)
    with pytest.raises(InputError, match="reference: 2 poses share"):
        evaluate_trajectory(ref, _estimate(truth, T_FRAME)[0])


@pytest.mark.slow
def test_records_which_input_was_which(tmp_path):
    truth = _truth(100)
    est, _ = _estimate(truth, T_FRAME)
    res = evaluate_trajectory(truth, est, reference_name="/data/truth_tum.txt", estimate_name="/run/traj.txt")
    res.save(tmp_path)
    js = json.loads((tmp_path / "trajectory.json").read_text())
    assert (js["reference"], js["estimate"]) == ("/data/truth_tum.txt", "/run/traj.txt")
    assert js["alignment"] == js["alignment_requested"] == "se3" and js["warnings"] == []
    # the top view's legend names both inputs (the estimate's entry was once added after the legend)
    fig = res.plot_xy()
    legend = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert legend == ["reference (truth_tum.txt)", "estimate (traj.txt)"]


def test_quick_ape_on_a_straight_path_aligns_by_the_first_pose():
    """ape_rmse_interpolated (the mapping tests' and benchmark's figure) on a straight truth, where
    Umeyama's SE(3) alignment is undetermined: aligned by the first pose (as evaluate_trajectory
    falls back), so a rigid offset costs nothing and a drift shows as its RMS."""
    from toolkit.evaluation.trajectory import ape_rmse_interpolated
    from toolkit.unwarp import Trajectory as Interp

    t = np.linspace(0.0, 10.0, 101)
    truth = np.repeat(np.eye(4)[None], len(t), axis=0)
    truth[:, 0, 3] = 0.5 * t  # a straight leg along x
    est = truth.copy()
    est[:, 1, 3] += 1.0  # a rigid offset
    assert ape_rmse_interpolated(Interp(t, est), Interp(t, truth)) < 1e-9
    est[:, 2, 3] += 0.01 * t  # plus a vertical drift of 1 cm/s
    assert ape_rmse_interpolated(Interp(t, est), Interp(t, truth)) == pytest.approx(
        np.sqrt(np.mean((0.01 * t) ** 2)), rel=1e-6)
