"""Checked odometry on the fast-turn sequence (scans 0.5 s apart, no IMU, turns up to 45° per
scan): it must notice every lost registration, recover it, and track the whole loop, where
plain KISS-ICP with the same voxel size loses track (issue 16)."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.evaluation.trajectory import ape_rmse_interpolated as ape
from toolkit.geometry.trajectory import Trajectory
from toolkit.mapping.kiss import kiss_icp_odometry
from toolkit.mapping.recovery import OdometryResult, RecoveryOptions, checked_odometry


@pytest.fixture(scope="module")
def fast_turns(npp_scene):
    from toolkit.sim.mapping_dataset import fast_turn_sequence

    return fast_turn_sequence(seed=0, n_rays=30_000, scene=npp_scene)


def plain_kiss_icp(seq) -> Trajectory:
    """KISS-ICP alone (constant-velocity prediction, no judgement, no deskew: whole scans at one
    instant) with the checked odometry's voxel size, poses world←sensor from the first truth pose."""
    return kiss_icp_odometry(((s, np.full(len(s), t)) for s, t in zip(seq.scans, seq.times, strict=True)),
                             voxel_size=RecoveryOptions().voxel_m, deskew=False, initial_pose=seq.truth.poses[0])


@pytest.mark.slow
def test_recovery_tracks_fast_turns_where_kiss_icp_is_lost(fast_turns):
    seq = fast_turns
    steps = np.degrees([np.arccos(np.clip((np.trace(a[:3, :3].T @ b[:3, :3]) - 1) / 2, -1, 1))
                        for a, b in zip(seq.truth.poses[:-1], seq.truth.poses[1:], strict=True)])
    assert steps.max() == pytest.approx(45.0) and np.all(np.diff(seq.times) == 0.5)
    res = checked_odometry(zip(seq.scans, seq.times, strict=True), RecoveryOptions(), initial_pose=seq.truth.poses[0])
    assert res.failed == []
    ape_checked = ape(res.trajectory, seq.truth)
    assert ape_checked <= 0.10  # issue 16: APE (evo, SE(3) alignment) <= 10 cm over the whole run
    # the recovery path carried the run: most scans that turned by 30° or more needed it (a turn
    # that the prediction happens to bridge registers without one, which is not a failure)
    turned = np.flatnonzero(steps >= 30.0) + 1
    assert len(set(turned) & set(res.recovered)) >= len(turned) / 2
    kiss = plain_kiss_icp(seq)
    np.testing.assert_array_equal(kiss.t, seq.times)  # one pose per scan
    ape_kiss = ape(kiss, seq.truth)
    assert ape_kiss > 10 * ape_checked and ape_kiss > 1.0  # KISS-ICP alone loses track
    assert "0 failed" in res.summary()


@pytest.mark.slow
def test_a_failed_frame_is_reported_not_carried_silently(fast_turns):
    seq = fast_turns
    rng = np.random.default_rng(0)
    junk = rng.uniform(-30, 30, (20_000, 3))  # no structure: cannot be registered anywhere
    frames = [(seq.scans[0], 0.0), (seq.scans[1], 0.5), (junk, 1.0), (seq.scans[2], 1.5)]
    res = checked_odometry(frames, RecoveryOptions(global_registration=False), initial_pose=seq.truth.poses[0])
    assert isinstance(res, OdometryResult)
    assert res.failed == [2]
    h = res.health[2]
    assert h.method == "failed" and not h.accepted and h.fitness < RecoveryOptions().min_fitness
    assert "1 failed (frames 2)" in res.summary()
    js = res.health_json()
    assert js["failed"] == [2] and len(js["per_frame"]) == 4
    # the frames around it are still tracked against the truth
    err = np.linalg.norm(res.trajectory.poses[[1, 3], :3, 3] - seq.truth.poses[[1, 2], :3, 3], axis=1)
    assert np.all(err < 0.1)


def test_options_are_range_checked():
    with pytest.raises(ValueError, match="odometry.voxel_m"):
        RecoveryOptions(voxel_m=0.0)
    with pytest.raises(ValueError, match="min_fitness"):
        RecoveryOptions(min_fitness=1.5)
