"""The GTSAM factor graph (Fig. 13): odometry, AHRS priors, NDT factors with Huber noise."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from toolkit.mapping.graph import GraphOptions, optimize_graph
from toolkit.mapping.ndt import NdtMatch


def _pose(yaw, x, y, roll=0.0, pitch=0.0):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix()
    T[:3, 3] = [x, y, 0.0]
    return T


def _chain(n=40):
    """Truth: a 1.5 m-step square loop."""
    poses, yaw, x, y = [], 0.0, 0.0, 0.0
    for k in range(n):
        poses.append(_pose(yaw, x, y))
        if k % 10 == 9:
            yaw += np.pi / 2
        x += 1.5 * np.cos(yaw)
        y += 1.5 * np.sin(yaw)
    return np.stack(poses)


def _drifted(truth, scale=1.03, yaw_rate=np.radians(0.4), tilt=np.radians(0.6)):
    """Odometry with scale error, yaw drift and a tilt bias growing along the chain."""
    out = [truth[0]]
    for k in range(1, len(truth)):
        rel = np.linalg.inv(truth[k - 1]) @ truth[k]
        rel[:3, 3] *= scale
        rel[:3, :3] = Rotation.from_euler("zx", [yaw_rate, tilt / len(truth)]).as_matrix() @ rel[:3, :3]
        out.append(out[-1] @ rel)
    return np.stack(out)


def _match(truth, i, j, sigma_t=0.005, sigma_r=np.radians(0.05), kind="consecutive", T=None):
    info = np.diag(np.r_[np.full(3, sigma_r**-2), np.full(3, sigma_t**-2)])
    meas = np.linalg.inv(truth[i]) @ truth[j] if T is None else T
    return NdtMatch(i, j, kind, meas, meas, 0.9, 0.1, True, True, "ok", info)


def _pos_err(est, truth):
    return np.linalg.norm(est[:, :3, 3] - truth[:, :3, 3], axis=1)


def test_ndt_factors_and_loop_remove_drift():
    truth = _chain()
    odo = _drifted(truth)
    matches = [_match(truth, k, k + 1) for k in range(len(truth) - 1)]
    matches.append(_match(truth, 0, len(truth) - 1, kind="loop"))
    res = optimize_graph(odo, odo, matches, None, GraphOptions())
    assert _pos_err(odo, truth).max() > 1.0
    assert _pos_err(res.poses, truth).max() < 0.01
    assert res.factors["ndt_consecutive"] == len(truth) - 1 and res.factors["ndt_loop"] == 1
    assert res.final_error < res.initial_error


def test_ahrs_priors_level_the_graph():
    truth = _chain()
    odo = _drifted(truth, scale=1.0, yaw_rate=0.0, tilt=np.radians(3.0))
    gravity = np.tile([0.0, 0.0, 1.0], (len(truth), 1))  # truth is level
    without = optimize_graph(odo, odo, [], None, GraphOptions())
    with_ahrs = optimize_graph(odo, odo, [], gravity, GraphOptions())

    def tilt(P):
        return np.degrees(np.arccos(np.clip(P[:, 2, 2], -1, 1)))

    assert tilt(without.poses).max() > 0.8
    assert tilt(with_ahrs.poses).max() < 0.3
    assert with_ahrs.factors["ahrs"] == len(truth)


def test_huber_limits_a_false_loop_closure():
    truth = _chain()
    odo = _drifted(truth)
    # consecutive candidates i→i+1 and i→i+2, as the pipeline builds them
    matches = [_match(truth, k, k + s) for s in (1, 2) for k in range(len(truth) - s)]
    bad = np.linalg.inv(truth[5]) @ truth[25]
    bad[:3, 3] += [3.0, -2.0, 0.0]
    first = optimize_graph(odo, odo, matches, None, GraphOptions()).poses  # as the pipeline: then loops
    matches.append(_match(truth, 5, 25, kind="loop", T=bad))
    robust = optimize_graph(first, odo, matches, None, GraphOptions(huber_k=1.345))
    gaussian = optimize_graph(first, odo, matches, None, GraphOptions(huber_k=1e6))
    assert _pos_err(gaussian.poses, truth).max() > 0.2
    assert _pos_err(robust.poses, truth).max() < 0.3 * _pos_err(gaussian.poses, truth).max()
