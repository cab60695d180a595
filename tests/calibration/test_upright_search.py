"""The upright search of stations without any initial pose (issue 17): the floor plane, the
mirror azimuth from the floor's thinness, the FFT correlation over the footprint × headings,
and the ambiguity error in a scene that repeats itself exactly."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.calibration import GroundTruth, MirrorParams
from toolkit.calibration.upright_search import (
    UPRIGHT,
    AmbiguousPoseError,
    OccupancyField,
    fit_floor,
    floor_azimuth,
    floor_height,
    search_upright,
)
from toolkit.geometry.mirror import nominal_mirror_plane
from toolkit.geometry.se3 import log_so3
from toolkit.geometry.tait_bryan import pose_from_tait_bryan, rot_x, rot_y

RADII = [1.0, 0.5, 0.25, 0.12]


def test_fit_floor_recovers_a_tilted_floor_among_clutter():
    rng = np.random.default_rng(3)
    tilt = rot_x(np.radians(2.0)) @ rot_y(np.radians(-1.5))  # the station's tilt in its level frame
    xy = rng.uniform(-12, 12, size=(3000, 2))
    floor = np.column_stack([xy, np.full(len(xy), -1.23) + rng.normal(0, 0.01, len(xy))])
    walls = rng.uniform([-12, -12, -1.2], [12, 12, 2.0], size=(1500, 3))
    level = np.vstack([floor, walls]) @ tilt.T  # what the tipped station sees, levelled by UPRIGHT only
    livox = level @ UPRIGHT  # UPRIGHT is a rotation: back to the Livox frame
    f = fit_floor(livox)
    n_true = tilt @ [0.0, 0.0, 1.0]
    assert np.degrees(np.arccos(min(1.0, f.normal @ n_true))) < 0.2
    assert abs(f.height_m - 1.23) < 0.01
    assert f.share == pytest.approx(len(floor) / (len(floor) + len(walls)), abs=0.03)
    L = f.levelling()
    np.testing.assert_allclose(L @ f.normal, [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(L @ L.T, np.eye(3), atol=1e-12)


def test_floor_height_of_a_cloud():
    rng = np.random.default_rng(0)
    P = np.vstack([np.column_stack([rng.uniform(0, 30, (5000, 2)), 0.42 + rng.normal(0, 0.005, 5000)]),
                   rng.uniform([0, 0, 0.42], [30, 30, 3.5], (3000, 3))])
    assert abs(floor_height(P) - 0.42) < 0.01


@pytest.fixture(scope="module")
def room(scene, station_poses):
    T = pose_from_tait_bryan(station_poses["s2"])
    raw, th, _ = scene.scan(T, 1.0, 0.02, seed=3)
    keep = np.linalg.norm(raw, axis=1) > 3.0
    rows = np.random.default_rng(1).permutation(np.flatnonzero(keep))[:20000]
    return T, raw[rows], th[rows]


def test_floor_azimuth_finds_the_mirror_without_pose_or_ground_truth(scene, room):
    _, raw, th = room

    def cloud(a):
        return MirrorParams(nominal_mirror_plane(a, 52.1, 0.153), scene.truth_axis).project(raw[:4000], th[:4000], "physical")

    az, floors, grid, scores = floor_azimuth([cloud])
    assert abs(np.degrees(np.angle(np.exp(1j * (az - scene.truth_azimuth))))) < 1.5
    assert floors[0].share > 0.3 and floors[0].share > 3 * np.median(scores)
    assert len(grid) == len(scores) == 36


@pytest.mark.slow
def test_search_upright_finds_the_station_and_refuses_a_repeated_scene(scene, room):
    T, raw, th = room
    mirror = MirrorParams(scene.truth_plane, scene.truth_axis)

    def cloud(rows):
        return mirror.project(raw[rows], th[rows], "physical")

    floor = fit_floor(cloud(np.arange(4000)))
    gt = GroundTruth.build(scene.gt[::3], 12)
    found = search_upright(gt, OccupancyField.build(gt.points), "s2", cloud, raw, th, floor, RADII)
    assert np.linalg.norm(found.pose[:3, 3] - T[:3, 3]) < 0.1
    assert np.degrees(np.linalg.norm(log_so3(found.pose[:3, :3] @ T[:3, :3].T))) < 1.0
    assert found.margin > 0.1 and found.as_dict()["candidates"] >= 2
    # the same room twice, 40 m apart: two poses fit equally and the search says so
    twin = np.vstack([scene.gt[::3], scene.gt[::3] + [40.0, 0.0, 0.0]])
    gt2 = GroundTruth.build(twin, 12)
    with pytest.raises(AmbiguousPoseError, match="ambiguous.*margin"):
        search_upright(gt2, OccupancyField.build(twin), "s2", cloud, raw, th, floor, RADII)
