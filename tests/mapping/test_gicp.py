"""The GICP candidate matcher (`toolkit.mapping.gicp`): both estimators recover a known motion
between two noisy scans of a box-shaped room, and the acceptance fitness does not depend on the
schedule's last correspondence distance."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tests.helpers.mapping import room_points
from toolkit.mapping.gicp import GicpOptions, match_gicp
from toolkit.mapping.ndt import _angle_deg


def _cloud(p: np.ndarray):
    import open3d as o3d

    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p)).voxel_down_sample(0.1)


@pytest.fixture(scope="module")
def pair():
    rng = np.random.default_rng(3)
    truth = np.eye(4)
    truth[:3, :3] = Rotation.from_euler("xyz", [0.5, -0.3, 4.0], degrees=True).as_matrix()
    truth[:3, 3] = [0.4, -0.25, 0.05]
    scene = room_points(rng)
    target = scene + rng.normal(0, 0.005, scene.shape)
    # the source scan sees the same room from the moved pose: target = truth · source
    src = (scene - truth[:3, 3]) @ truth[:3, :3] + rng.normal(0, 0.005, scene.shape)
    return _cloud(target), _cloud(src), truth


@pytest.mark.parametrize("estimator", ["generalized", "point_to_plane"])
def test_both_estimators_recover_the_motion(pair, estimator):
    target, source, truth = pair
    m = match_gicp(target, source, np.eye(4), GicpOptions(estimator=estimator, downsample_m=0.1))
    err = np.linalg.inv(truth) @ m.transformation
    assert m.accepted, m.reason
    assert np.linalg.norm(err[:3, 3]) < 0.005 and _angle_deg(err) < 0.05
    assert m.fitness > 0.9


def test_fitness_is_measured_at_its_own_distance(pair):
    """A schedule ending at 0.05 m (finer than the 0.1 m voxels) left Open3D's own fitness low
    enough to reject every match; the acceptance fitness is the share within `fitness_distance_m`."""
    import open3d as o3d

    target, source, _ = pair
    opts = GicpOptions(downsample_m=0.1, max_distance_m=(1.5, 0.6, 0.25, 0.05))
    m = match_gicp(target, source, np.eye(4), opts)
    ev = o3d.pipelines.registration.evaluate_registration(source, target, opts.fitness_distance_m, m.transformation)
    assert m.fitness == pytest.approx(ev.fitness) and m.accepted
    # the default schedule ends at that distance: Open3D's own fitness is used, and it is the same
    d = match_gicp(target, source, np.eye(4), GicpOptions(downsample_m=0.1))
    ev = o3d.pipelines.registration.evaluate_registration(source, target, opts.fitness_distance_m, d.transformation)
    assert d.fitness == pytest.approx(ev.fitness)


def test_unknown_estimator_is_an_error():
    with pytest.raises(ValueError, match="estimator"):
        GicpOptions(estimator="point_to_point")


def test_a_match_rejected_for_its_correction_writes_to_json(pair):
    """A correction beyond the bounds (the pose-free IMM map: pieces placed by prediction) is
    rejected, and its record stays JSON (a NumPy bool from the bound check broke graph.json)."""
    import json

    target, source, _ = pair
    m = match_gicp(target, source, np.eye(4), GicpOptions(downsample_m=0.1, max_correction_m=0.1))
    assert not m.accepted and m.reason == "correction too large"
    assert json.loads(json.dumps(m.summary()))["accepted"] is False


def test_normals_given_once_give_open3d_own_result(pair):
    """`match_gicp` gives a cloud without normals the ones Open3D's GICP estimates on every call
    (`with_gicp_normals`): the match equals Open3D's schedule run on clouds without them."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    target, source, _ = pair
    bare_t, bare_s = (o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(c.points))) for c in (target, source))
    opts = GicpOptions(downsample_m=0.1)
    T = np.eye(4)
    for d in opts.max_distance_m:
        T = np.asarray(reg.registration_generalized_icp(
            bare_s, bare_t, d, T, reg.TransformationEstimationForGeneralizedICP(),
            reg.ICPConvergenceCriteria(max_iteration=opts.max_iterations)).transformation)
    assert not bare_t.has_normals()  # Open3D works on copies
    fresh_t, fresh_s = (o3d.geometry.PointCloud(c) for c in (bare_t, bare_s))
    m = match_gicp(fresh_t, fresh_s, np.eye(4), opts)
    assert fresh_t.has_normals() and fresh_s.has_normals()
    np.testing.assert_allclose(m.transformation, T, atol=1e-9)  # Open3D's threaded sums: not bit-equal
    normals = np.asarray(fresh_t.normals).copy()
    again = match_gicp(fresh_t, fresh_s, np.eye(4), opts)
    np.testing.assert_array_equal(np.asarray(fresh_t.normals), normals)  # not estimated again
    np.testing.assert_allclose(again.transformation, m.transformation, atol=1e-9)
