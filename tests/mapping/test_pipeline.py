"""End-to-end mapping on the synthetic NPP loop: EKF → submaps → NDT → graph, against truth."""

from __future__ import annotations

import numpy as np
import pytest

from tests.helpers.mapping import surface_distance
from toolkit.evaluation.trajectory import ape_rmse_interpolated as ape_rmse
from toolkit.mapping.pipeline import (
    MappingOptions,
    build_map,
    consecutive_pairs,
    corrected_trajectory,
    loop_candidates,
    map_points,
)
from toolkit.mapping.submaps import SubmapBuilder

pytestmark = pytest.mark.slow  # the synthetic mapping run and whole maps


@pytest.fixture(scope="module")
def mapped(synthetic_run):
    run = synthetic_run
    opts = MappingOptions()
    b = SubmapBuilder(run.ekf, opts.submap_distance_m, run.extrinsic, voxel_m=opts.submap_voxel_m)
    for s in range(0, len(run.t), 500_000):
        b.add(run.points[s:s + 500_000], run.t[s:s + 500_000])
    subs = b.finish()
    accel = (run.imu.t, run.imu.linear_acceleration)
    return run, subs, build_map(subs, attitude=run.ekf, options=opts, trajectory=run.ekf, accelerometer=accel)


def test_trajectory_accuracy_against_truth(mapped):
    run, _, res = mapped
    ape_ekf = ape_rmse(run.ekf, run.truth)
    ape_map = ape_rmse(corrected_trajectory(run.ekf, res), run.truth)
    assert ape_map <= 0.05
    assert ape_ekf >= 5 * ape_map


def test_map_on_truth_surface(mapped):
    run, subs, res = mapped
    xyz, ids, t = map_points(subs, res, voxel_m=0.05)
    d = surface_distance(run.scene, xyz)
    d_ekf = surface_distance(run.scene, map_points(subs, _unoptimised(res), voxel_m=0.05)[0])
    assert np.median(d) <= 0.02  # issue 6: map-to-truth-surface median ≤ 2 cm
    assert np.median(d_ekf) > 2 * np.median(d)
    assert ids.min() == 0 and ids.max() == len(subs) - 1
    assert np.all(np.diff(ids) >= 0)
    assert t.min() >= run.t.min() and t.max() <= run.t.max()


def _unoptimised(res):
    import dataclasses

    return dataclasses.replace(res, poses=res.initial_poses)


def test_graph_report(mapped):
    _, subs, res = mapped
    g = res.graph_json()
    assert len(g["nodes"]) == len(subs)
    f = g["factors"]
    assert f["odometry"] == len(subs) - 1 and f["ahrs"] == len(subs)
    assert f["ndt_loop"] >= 1  # the loop was closed
    acc, rej = g["ndt"]["accepted"], g["ndt"]["rejected"]
    assert len(acc) + len(rej) == g["ndt"]["candidates"]
    assert f["ndt_consecutive"] + f["ndt_loop"] == len(acc)
    assert all(0.0 <= m["fitness"] <= 1.0 for m in acc + rej)
    assert all(m["reason"] != "ok" for m in rej)


def test_candidate_selection():
    assert consecutive_pairs(4, 2) == [(0, 1), (1, 2), (2, 3), (0, 2), (1, 3)]
    poses = np.tile(np.eye(4), (30, 1, 1))
    ang = np.linspace(0, 2 * np.pi, 30, endpoint=False)
    poses[:, 0, 3], poses[:, 1, 3] = 5 * np.cos(ang), 5 * np.sin(ang)  # 31 m circle
    pairs = loop_candidates(poses, MappingOptions(loop_radius_m=2.0, loop_min_separation_m=15.0, loop_stride=1))
    assert pairs and all(j > i for i, j in pairs)
    assert all(np.linalg.norm(poses[i, :3, 3] - poses[j, :3, 3]) < 2.0 for i, j in pairs)
    assert (0, 29) in pairs
