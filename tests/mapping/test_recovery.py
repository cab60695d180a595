"""Checked odometry on the fast-turn sequence (scans 0.5 s apart, no IMU, turns up to 45° per
scan): it must notice every lost registration, recover it, and track the whole loop, where
plain KISS-ICP with the same voxel size loses track (issue 16)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from toolkit.evaluation.trajectory import ape_rmse_interpolated as ape
from toolkit.geometry.trajectory import Trajectory
from toolkit.mapping.kiss import kiss_icp_odometry
from toolkit.mapping.recovery import CheckedOdometry, OdometryResult, RecoveryOptions, checked_odometry


@pytest.fixture(scope="module")
def fast_turns(npp_scene):
    """The benchmark's fast-turn loop (`bench_mapping_recovery.py`, 30 000 rays per scan)."""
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


def test_prior_and_grid_options_are_range_checked():
    with pytest.raises(ValueError, match="prior_min_fitness"):
        RecoveryOptions(prior_min_fitness=0.0)
    with pytest.raises(ValueError, match="grid_radius_m"):
        RecoveryOptions(grid_radius_m=-1.0)
    with pytest.raises(ValueError, match="max_iterations"):
        RecoveryOptions(max_iterations=0)
    with pytest.raises(ValueError, match="rejoin"):
        RecoveryOptions(rejoin_min_fitness=0.0)
    with pytest.raises(ValueError, match="free_space_weight"):
        RecoveryOptions(free_space_weight=-1.0)


@pytest.fixture(scope="module")
def stop_and_go(npp_scene):
    """Three scans of the NPP hall with stop-and-go steps: 6 m and a 90° turn, then 5 m."""
    from toolkit.geometry.tait_bryan import pose_from_tait_bryan
    from toolkit.sim.mapping_dataset import multibeam_scan

    poses = np.stack([pose_from_tait_bryan(np.array([x, y, 0.8, 0.0, 0.0, np.radians(h)]))
                      for x, y, h in [(12.0, 12.0, 0.0), (18.0, 12.5, 90.0), (18.5, 14.0, 60.0)]])
    rng = np.random.default_rng(4)
    return [multibeam_scan(npp_scene, T, 20_000, rng) for T in poses], poses


@pytest.mark.slow
def test_grid_recovers_stop_and_go_steps_without_prediction(stop_and_go):
    scans, truth = stop_and_go
    frames = list(zip(scans, [0.0, 1.0, 2.0], strict=True))
    plain = checked_odometry(frames, RecoveryOptions(global_registration=False), initial_pose=truth[0])
    assert plain.failed  # the ±2 m ring and headings of the default search cannot reach 6 m
    res = checked_odometry(frames, RecoveryOptions(global_registration=False, grid_radius_m=8.0),
                           initial_pose=truth[0])
    assert res.failed == [] and [h.method for h in res.health[1:]] == ["grid", "grid"]
    err = np.linalg.norm(res.trajectory.poses[:, :3, 3] - truth[:, :3, 3], axis=1)
    assert np.max(err) <= 0.05


@pytest.mark.slow
def test_search_every_frame_checks_frames_tracking_would_take(npp_scene):
    """With `search_every_frame` a frame that tracking registers is searched too, the tracked pose
    competing (the IMM scans: a tracking that fits can have slid along a street); here both agree."""
    from toolkit.geometry.tait_bryan import pose_from_tait_bryan
    from toolkit.sim.mapping_dataset import multibeam_scan

    truth = np.stack([pose_from_tait_bryan(np.array([12.0 + 0.3 * k, 12.0, 0.8, 0.0, 0.0, 0.0])) for k in range(3)])
    rng = np.random.default_rng(5)
    frames = [(multibeam_scan(npp_scene, T, 20_000, rng), float(k)) for k, T in enumerate(truth)]
    opts = RecoveryOptions(global_registration=False, grid_radius_m=8.0)
    assert [h.method for h in checked_odometry(frames, opts, initial_pose=truth[0]).health[1:]] == ["tracking"] * 2
    res = checked_odometry(frames, dataclasses.replace(opts, search_every_frame=True), initial_pose=truth[0])
    assert [h.method for h in res.health[1:]] == ["grid"] * 2 and res.recovered == [1, 2]
    assert np.max(np.linalg.norm(res.trajectory.poses[:, :3, 3] - truth[:, :3, 3], axis=1)) <= 0.05


@pytest.mark.slow
def test_rough_prior_is_refined_coarse_to_fine_within_its_bounds(stop_and_go):
    from toolkit.mapping.ndt import _angle_deg

    scans, truth = stop_and_go
    frames = list(zip(scans, [0.0, 1.0, 2.0], strict=True))
    wrong = truth.copy()
    wrong[1] = truth[1] @ np.array([[np.cos(0.14), -np.sin(0.14), 0, 1.6], [np.sin(0.14), np.cos(0.14), 0, -0.8],
                                    [0, 0, 1, 0], [0, 0, 0, 1.0]])  # 1.8 m / 8° off
    res = checked_odometry(frames, RecoveryOptions(global_registration=False), priors=wrong)
    assert res.failed == []
    err = np.linalg.norm(res.trajectory.poses[:, :3, 3] - truth[:, :3, 3], axis=1)
    assert np.max(err) <= 0.05
    assert res.health[1].correction_m == pytest.approx(1.79, abs=0.05)
    assert res.health[1].correction_deg == pytest.approx(_angle_deg(np.linalg.inv(wrong[1]) @ truth[1]), abs=0.5)
    # a prior that is farther off than its bounds is not "corrected" to wherever ICP ends up
    tight = checked_odometry(frames, RecoveryOptions(global_registration=False, prior_max_correction_m=0.5,
                                                     prior_sigma_m_per_m=0.0), priors=wrong)
    assert 1 in tight.failed and "failed" in tight.summary()


@pytest.mark.slow
def test_a_segment_rejoins_the_map_where_its_frames_fit(stop_and_go):
    """Frames tracked on their own after a lost one (a segment, in a world that starts at a wrong
    prediction) are placed back on the map by the correlative search; a segment that fits
    nowhere is not."""
    from toolkit.geometry.tait_bryan import pose_from_tait_bryan

    scans, truth = stop_and_go
    odo = CheckedOdometry(RecoveryOptions(global_registration=False, grid_radius_m=8.0), truth[0])
    odo.register(scans[0], 0.0)
    frames = [odo.preprocess(s)[0] for s in scans[1:]]
    wrong = pose_from_tait_bryan(np.array([9.0, -4.0, 0.0, 0.0, 0.0, np.radians(40.0)]))
    seg_poses = [wrong @ T for T in truth[1:]]  # the segment's world: off by 9.8 m / 40°
    joined = odo.rejoin(frames, seg_poses)
    assert joined is not None
    C, fitness = joined
    placed = [C @ P for P in seg_poses]
    err = [np.linalg.norm(P[:3, 3] - T[:3, 3]) for P, T in zip(placed, truth[1:], strict=True)]
    assert max(err) <= 0.05 and fitness >= RecoveryOptions().rejoin_min_fitness
    odo.adopt(frames, placed)
    np.testing.assert_allclose(odo.last_pose, placed[-1])
    assert len(odo.local_map.point_cloud()) > 0 and odo.fitness(odo.preprocess(scans[2])[1], truth[2]) > 0.9
    junk = np.random.default_rng(1).uniform(-30, 30, (20_000, 3))
    assert odo.rejoin([odo.preprocess(junk)[0]], [np.eye(4)]) is None


@pytest.mark.slow
def test_a_segment_that_fits_nowhere_goes_on_as_a_new_piece_and_says_so():
    """Three scans in one room, then six in another with no overlap: the later ones cannot be
    placed on the first room (fitness, not a guess), so after the rejoin tries they form piece 1,
    registered to each other, and the summary says the pieces' places are unverified."""
    rng = np.random.default_rng(8)
    room_a = _box_room(rng)
    room_b = _box_room(rng) * np.array([1.7, 0.5, 1.0])  # 34 m x 7 m: fits nowhere on A
    truth = np.stack([np.eye(4)] * 9)
    truth[:, 0, 3] = np.r_[np.arange(3) * 0.4 - 2.0, np.arange(6) * 0.4 - 2.0]
    truth[:, 2, 3] = 1.5
    frames = [(((room_a if k < 3 else room_b) - T[:3, 3]) @ T[:3, :3], float(k)) for k, T in enumerate(truth)]
    res = checked_odometry(frames, RecoveryOptions(global_registration=False, grid_radius_m=4.0))
    assert res.failed == [] and res.pieces == [[0, 1, 2], list(range(3, 9))]
    assert res.health[3].method == "piece" and {h.piece for h in res.health[3:]} == {1}
    assert "in 2 pieces (starting at frames 0, 3)" in res.summary() and "unverified" in res.summary()
    assert res.health_json()["pieces"] == [0, 3]
    assert res.piece_pairs() == [(0, 1), (1, 2)] + [(k, k + 1) for k in range(3, 8)]  # not 2-3: across pieces
    # within the piece the steps are right (0.4 m along x)
    steps = np.linalg.norm(np.diff(res.trajectory.poses[3:, :3, 3], axis=0), axis=1)
    np.testing.assert_allclose(steps, 0.4, atol=0.03)


def _box_room(rng: np.random.Generator, n: int = 6000) -> np.ndarray:
    """Points on the walls, floor and ceiling of a 20 m × 14 m × 4 m room with a pillar, world frame."""
    u = rng.uniform(size=(n, 2))
    faces = [np.c_[u[:, 0] * 20 - 10, np.full(n, 7.0), u[:, 1] * 4], np.c_[u[:, 0] * 20 - 10, np.full(n, -7.0), u[:, 1] * 4],
             np.c_[np.full(n, 10.0), u[:, 0] * 14 - 7, u[:, 1] * 4], np.c_[np.full(n, -10.0), u[:, 0] * 14 - 7, u[:, 1] * 4],
             np.c_[u[:, 0] * 20 - 10, u[:, 1] * 14 - 7, np.zeros(n)],
             np.c_[3 + u[:, 0], np.full(n, 2.0), u[:, 1] * 4], np.c_[np.full(n, 3.0), 2 + u[:, 0], u[:, 1] * 4]]
    return np.vstack(faces)


def test_a_frame_without_usable_points_fails_and_never_starts_the_map():
    # an all-NaN scan first and an out-of-range one later: both are reported failed (not "first"
    # with fitness 1), the first real scan starts the map at its prior, the rest is tracked
    rng = np.random.default_rng(3)
    room = _box_room(rng)
    truth = np.stack([np.eye(4)] * 5)
    truth[:, 0, 3] = np.arange(5) * 0.3 - 2.0
    truth[:, 2, 3] = 1.5

    def seen_from(T):
        return (room - T[:3, 3]) @ T[:3, :3]

    frames = [(np.full((500, 3), np.nan), 0.0), (seen_from(truth[1]), 0.1), (seen_from(truth[2]), 0.2),
              (rng.uniform(-0.5, 0.5, (3000, 3)), 0.3), (seen_from(truth[4]), 0.4)]
    opts = RecoveryOptions(global_registration=False, min_range_m=1.0)
    res = checked_odometry(frames, opts, priors=truth)
    assert res.failed == [0, 3]
    assert [h.method for h in res.health] == ["failed", "first", "prior", "failed", "prior"]
    assert res.health[0].fitness == 0.0 and not res.health[0].accepted
    np.testing.assert_allclose(res.trajectory.poses[1], truth[1], atol=1e-12)
    err = np.linalg.norm(res.trajectory.poses[[2, 4], :3, 3] - truth[[2, 4], :3, 3], axis=1)
    assert np.all(err < 0.02)
    # without priors the same: the prediction carries nothing from the empty frames
    res = checked_odometry(frames, opts, initial_pose=truth[1])
    assert res.failed == [0, 3] and res.health[1].method == "first"
    np.testing.assert_allclose(res.trajectory.poses[1], truth[1], atol=1e-12)
    with pytest.raises(ValueError, match="min_points"):
        RecoveryOptions(min_points=0)


def test_free_space_decides_only_between_poses_that_fit_about_as_well():
    """A pose that fits half as well never wins on free space alone (IMM scan 44: 37 m off and
    turned 180° at fitness 0.44 outscored the right pose at 0.88); between poses that fit about as
    well the one whose rays see through less of the map wins (a slide along a street)."""
    odo = CheckedOdometry(RecoveryOptions())
    right, far = np.eye(4), np.eye(4)
    far[:3, 3] = [37.0, 0.0, 0.0]
    fit, pose = odo._consistent([(0.44, 0.44, far), (0.30, 0.88, right)], 0.3)
    assert fit == 0.88 and pose is right
    fit, pose = odo._consistent([(0.60, 0.80, far), (0.30, 0.82, right)], 0.3)  # free space decides
    assert fit == 0.80 and pose is far
    assert odo._consistent([(0.44, 0.44, far), (0.30, 0.88, right)], 0.9) is None  # none fits enough
    with pytest.raises(ValueError, match="fitness_share_of_best"):
        RecoveryOptions(fitness_share_of_best=1.5)
    with pytest.raises(ValueError, match="search_every_frame needs"):
        RecoveryOptions(search_every_frame=True)  # with the grid off there is nothing to search with
