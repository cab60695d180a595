"""Submaps over travelled distance (§5), graded against the truth trajectory."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.mapping.submaps import SubmapBuilder, node_times
from toolkit.unwarp import Trajectory


def _straight(v: float = 0.5, seconds: float = 20.0) -> Trajectory:
    t = np.arange(0.0, seconds, 0.01)
    poses = np.tile(np.eye(4), (len(t), 1, 1))
    poses[:, 0, 3] = v * t
    return Trajectory(t, poses)


def test_node_times_follow_distance():
    traj = _straight(0.5, 20.0)
    t = node_times(traj, 1.5)
    np.testing.assert_allclose(t, np.arange(len(t)) * 3.0, atol=1e-6)
    assert len(t) == 7  # 0, 1.5, ..., 9 m of 9.995 m


def test_node_times_hold_during_a_stop():
    t = np.arange(0.0, 30.0, 0.01)
    x = np.where(t < 10, 0.5 * t, np.where(t < 20, 5.0, 5.0 + 0.5 * (t - 20)))
    poses = np.tile(np.eye(4), (len(t), 1, 1))
    poses[:, 0, 3] = x
    nt = node_times(Trajectory(t, poses), 2.0)
    # nodes at 0, 2, 4 m (t = 0, 4, 8 s), 6 m at t = 22 s, 8 m at t = 26 s
    np.testing.assert_allclose(nt, [0.0, 4.0, 8.0, 22.0, 26.0], atol=0.011)


@pytest.mark.slow
def test_builder_points_in_reference_frame(synthetic_run):
    run = synthetic_run
    sel = slice(0, 400_000)
    b = SubmapBuilder(run.truth, 1.5, run.extrinsic)
    b.add(run.points[sel], run.t[sel])
    subs = b.finish()
    assert len(subs) >= 3
    # each point, moved by its node's truth pose, lies on the truth surface (up to range noise)
    from tests.helpers.mapping import surface_distance

    for s in subs[:3]:
        world = s.points.astype(float) @ s.pose[:3, :3].T + s.pose[:3, 3]
        assert np.median(surface_distance(run.scene, world)) < 0.012
        assert s.times.min() >= s.t0 - 1e-9
    # chunked adding gives the same submaps
    b2 = SubmapBuilder(run.truth, 1.5, run.extrinsic)
    for s0 in range(0, 400_000, 65_536):
        b2.add(run.points[s0:min(s0 + 65_536, 400_000)], run.t[s0:min(s0 + 65_536, 400_000)])
    subs2 = b2.finish()
    assert [len(s) for s in subs2] == [len(s) for s in subs]
    np.testing.assert_allclose(subs2[1].points, subs[1].points, atol=1e-5)
    # a chunk wholly outside the trajectory's time span adds nothing (a wrong time offset)
    b3 = SubmapBuilder(run.truth, 1.5, run.extrinsic)
    b3.add(run.points[:1000], run.t[:1000] + 1e9)
    assert b3.finish() == []


@pytest.mark.slow
def test_voxel_thinning_keeps_measured_times(synthetic_run):
    run = synthetic_run
    b = SubmapBuilder(run.truth, 1.5, run.extrinsic, voxel_m=0.1)
    b.add(run.points[:200_000], run.t[:200_000])
    subs = b.finish()
    full = SubmapBuilder(run.truth, 1.5, run.extrinsic)
    full.add(run.points[:200_000], run.t[:200_000])
    subs_full = full.finish()
    assert len(subs[0]) < 0.6 * len(subs_full[0])
    keys = np.floor(subs[0].points / 0.1).astype(np.int64)
    assert len(np.unique(keys, axis=0)) == len(keys)  # one point per voxel
    assert np.isin(subs[0].times, run.t).all()
    with pytest.raises(ValueError):
        node_times(run.truth, 0.0)


def test_submap_distance_is_range_checked():
    """Issue 18: `submap_distance_m: 1e-6` asked for 3.65 GB before a misleading error."""
    import pytest
    from pydantic import ValidationError

    from toolkit.geometry.trajectory import Trajectory
    from toolkit.mapping.config import MappingSection
    from toolkit.mapping.submaps import MAX_NODES, node_times

    with pytest.raises(ValidationError, match="greater than or equal to 0.05"):
        MappingSection(submap_distance_m=1e-6)
    poses = np.tile(np.eye(4), (2, 1, 1))
    poses[1, 0, 3] = 300.0
    traj = Trajectory(np.array([0.0, 600.0]), poses)
    with pytest.raises(ValueError, match=f"limit {MAX_NODES}"):
        node_times(traj, 1e-6)
    assert len(node_times(traj, 1.5)) == 200
