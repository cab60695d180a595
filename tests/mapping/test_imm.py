"""The 66 real IMM stop-and-go scans (issue 16), mapped with and without their rough poses.

The XML's poses are odometry-grade (a fine ICP moves consecutive pairs by 0.39 m / 2.2° median),
not a truth, so the measures are the map's self-consistency: the correction a fine point-to-plane
ICP (Open3D, independent of the mapping's KISS-ICP odometry and GICP factors) still applies
between consecutive scans, and how thin the map's planar surfaces are against one scan's noise.
The scans are used whole: mapped and measured on every second point, the same map's median angle
read 0.108° against 0.076° on the whole scans (the measure's own noise), and the map itself came
out 0.087° against 0.063° (2026-12-17).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from toolkit.mapping.recovery import RecoveryOptions

pytestmark = pytest.mark.xdist_group("imm")  # one worker maps the scans once for all the tests here

#: the odometry settings for these scans: up to 80 m range; stop-and-go steps up to 20.5 m leave
#: a partial overlap, so 30 % inliers pass; without poses the heading × translation grid covers
#: the steps the constant-velocity prediction misses (up to 10 m off); 100 ICP iterations (a
#: frame that converges needs far fewer; one that slides along a street would spend 500)
IMM_ODOMETRY = RecoveryOptions(voxel_m=0.5, max_range_m=80.0, min_fitness=0.3, grid_radius_m=10.0,
                               global_registration=False, max_iterations=100)
#: without poses the correlative search reaches 30 m (the longest step is 20.5 m) and checks every
#: frame: a tracking that fits can have slid along the street (scan 3: fitness 0.755, 2.9 m off)
IMM_POSE_FREE = dataclasses.replace(IMM_ODOMETRY, grid_radius_m=30.0, search_every_frame=True)


@pytest.fixture(scope="module")
def imm(realdata):
    d = realdata / "imm"
    if not (d / "data_processed").is_dir():
        pytest.skip(f"{d} not available (the real IMM scans are not part of a user's clone)")
    frames, priors = load_imm(d)
    assert len(frames) == 66
    return frames, priors


def load_imm(d):
    """(frames: (points, t) per scan, rough prior poses) of the IMM folder `d`."""
    from toolkit.io.poses import read_initial_poses
    from toolkit.io.scans import ScanFolder

    folder = ScanFolder(d / "data_processed")
    priors = read_initial_poses(d / "model_processed_pointXYZIRNL.xml", len(folder),
                                names=[f.name for f in folder.files])
    return list(folder), priors


def imm_clouds(frames):
    """Open3D clouds (0.1 m voxels, normals) of the scans, for `pairwise_corrections`."""
    import open3d as o3d

    out = []
    for p, _ in frames:
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p)).voxel_down_sample(0.1)
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=0.5, max_nn=30))
        out.append(pc)
    return out


def world(frames, poses):
    return [p @ T[:3, :3].T + T[:3, 3] for (p, _), T in zip(frames, poses, strict=True)]


def overlap_with_before(frames, poses, inlier_m: float = 0.5, max_range_m: float = 80.0) -> np.ndarray:
    """Share of scan k's points (every 10th, 1–80 m) within `inlier_m` of any scan before it, at
    `poses`; 0 for scan 0. How much a scan can be registered by at all, whatever the method."""
    from scipy.spatial import cKDTree

    pts = []
    for (p, _), T in zip(frames, poses, strict=True):
        r = np.linalg.norm(p, axis=1)
        p = p[(r > 1.0) & (r < max_range_m)]
        pts.append(p @ T[:3, :3].T + T[:3, 3])
    out = np.zeros(len(pts))
    for k in range(1, len(pts)):
        d, _ = cKDTree(np.vstack(pts[:k])).query(pts[k][::10], distance_upper_bound=inlier_m, workers=-1)
        out[k] = float(np.mean(np.isfinite(d)))
    return out


@pytest.fixture(scope="module")
def clouds(imm):
    return imm_clouds(imm[0])


@pytest.fixture(scope="module")
def mapped(imm):
    from toolkit.mapping.scan_map import map_scans

    frames, priors = imm
    return map_scans(frames, priors=priors, odometry=IMM_ODOMETRY)


@pytest.mark.slow
def test_rough_poses_as_priors_make_a_consistent_map(imm, clouds, mapped):
    """The rough poses' own figures (0.39 m / 2.2° median correction) are the benchmark's
    (`bench_mapping_recovery.py`); here their planar thickness shows them rough: 4 s, where 65 more
    pairwise ICPs took 70 s."""
    from toolkit.mapping.scan_map import pairwise_corrections, planar_thickness

    frames, priors = imm
    res = mapped
    assert res.odometry.failed == [] and len(res.nodes) == 66
    pairs = [(i, i + 1) for i in range(len(frames) - 1)]
    after = pairwise_corrections(clouds, res.trajectory.poses, pairs)
    # issue 16: <= 2 cm / 0.1°; measured 1.42 cm / 0.063° (2026-12-17)
    assert np.median(after[:, 0]) <= 0.02 and np.median(after[:, 1]) <= 0.1
    # planar surfaces: from several times one scan's noise to about it
    thin0 = planar_thickness(world(frames, priors))
    thin = planar_thickness(world(frames, res.trajectory.poses))
    assert thin.cells > 1000 and thin0.ratio > 3.0  # rough poses: 4.42x one scan's noise (2 m cells)
    assert thin.ratio <= 1.3  # measured 1.28x (2026-12-17)


@pytest.fixture(scope="module")
def free(imm):
    from toolkit.mapping.scan_map import map_scans

    frames, _ = imm
    return map_scans(frames, odometry=IMM_POSE_FREE)


@pytest.mark.slow
def test_without_poses_the_odometry_goes_through_in_pieces(imm, free, mapped):
    """Without poses every frame is searched (stop-and-go steps of 1–20.5 m). The 20.5 m step to
    scan 14 cannot be registered: at the prior map's poses scan 14 overlaps the scans before it by
    11 %, every other scan by ≥ 53 %, and places 40 m along the street fit it better (fitness
    0.32 against 0.08, or 0.20 after ICP, at its place, with scans 14–16 together). So scans
    14 on go on as a piece of their own, placed where 14 was predicted, and the summary says that
    this place is unverified (measured 2026-12-18: 66 of 66 in 2 pieces, at 0 and 14, 3 of them
    rejoined after a lost frame; runs differ a little, KISS-ICP's threads). Issue 16 asks for all 66
    in one: not met."""
    frames, _ = imm
    odo = free.odometry
    overlap = overlap_with_before(frames, mapped.trajectory.poses)
    assert overlap[14] < 0.15 and np.sum(overlap[1:] < 0.35) == 1  # the one link geometry cannot make
    pieces = [p[0] for p in odo.pieces]
    assert pieces[:2] == [0, 14] and len(pieces) <= 4 and len(odo.failed) <= 5
    assert odo.health[14].method == "piece" and "unverified" in odo.summary()
    assert odo.recovered[:13] == list(range(1, 14))  # every frame searched (`search_every_frame`)
    assert {odo.health[k].method for k in range(1, 14)} == {"grid"}


@pytest.mark.slow
def test_without_poses_the_pieces_are_consistent_maps(imm, clouds, free, mapped):
    """Within its pieces the pose-free map is as self-consistent as the map made with the priors
    (median 1.3 cm / 0.066° over 64 pairs, worst 9.8 cm, 2026-12-18), and its steps agree with that
    map's but for a few along-street slides of 3–4 m (the prior map's at 52–53; at 64 the two maps
    differ by 2.8 m, each consistent there on its own).
    Scans 0–13: every step within 7 cm of the prior map's (tracking alone let scan 3 slide 2.9 m
    at fitness 0.755)."""
    from toolkit.mapping.scan_map import pairwise_corrections, relative_poses

    frames, _ = imm
    pairs = free.odometry.piece_pairs()
    assert len(pairs) >= 55
    c = pairwise_corrections(clouds, free.trajectory.poses, pairs)
    assert np.median(c[:, 0]) <= 0.02 and np.median(c[:, 1]) <= 0.1
    d = np.linalg.inv(relative_poses(mapped.trajectory.poses, pairs)) @ relative_poses(free.trajectory.poses, pairs)
    step = np.linalg.norm(d[:, :3, 3], axis=1)
    assert np.sum(step > 0.2) <= 4
    first = [k for k, (i, _) in enumerate(pairs) if i < 13]
    assert len(first) == 13 and np.max(step[first]) <= 0.2
