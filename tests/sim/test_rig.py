"""Physics of the simulated mirror rig: points on surfaces, mirror model, ranges, occlusion."""

from __future__ import annotations

import dataclasses

import numpy as np
import open3d as o3d
import pytest

from toolkit.geometry import mirror
from toolkit.geometry.tait_bryan import pose_from_tait_bryan
from toolkit.sim import rig as rigmod
from toolkit.sim.scenes import WALL, MeshBuilder, build_scene


@pytest.fixture(scope="module")
def parking():
    return build_scene("parking")


def _quiet_rig(**kw) -> rigmod.RigConfig:
    return rigmod.RigConfig(range_sigma_m=0.0, angle_sigma_deg=0.0, **kw)


@pytest.fixture(scope="module")
def quiet_scan(parking):
    T = pose_from_tait_bryan(parking.stations["s3"])
    return T, rigmod.scan_rig(parking, _quiet_rig(), 0.0, 0.3, rigmod.static_pose(T), seed=3)


def test_world_points_lie_on_scene_surfaces(parking, quiet_scan):
    _, scan = quiet_scan
    assert scan.hit.mean() > 0.7
    rc = o3d.t.geometry.RaycastingScene()
    rc.add_triangles(o3d.core.Tensor(parking.vertices.astype(np.float32)),
                     o3d.core.Tensor(parking.triangles.astype(np.uint32)))
    W = scan.world[scan.hit]
    ans = rc.compute_closest_points(o3d.core.Tensor(W.astype(np.float32)))
    assert np.percentile(np.linalg.norm(ans["points"].numpy() - W, axis=1), 99) < 1e-3  # float32 search
    # exact: the distance (float64) to the plane of the nearest triangle
    tri = parking.triangles[ans["primitive_ids"].numpy().astype(np.int64)]
    v0, v1, v2 = (parking.vertices[tri[:, k]] for k in range(3))
    n = np.cross(v1 - v0, v2 - v0)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    assert np.percentile(np.abs(np.einsum("ij,ij->i", W - v0, n)), 99.9) < 1e-6


def test_noise_free_raw_points_invert_with_the_mirror_model(quiet_scan):
    """The lead's mirror model (written independently) maps the raw points onto the truth."""
    T, scan = quiet_scan
    rig = _quiet_rig()
    h = scan.hit
    P = mirror.project(scan.raw[h], scan.theta[h], np.asarray(rig.mirror_plane), rig.axis_pose())
    np.testing.assert_allclose(P, scan.livox_truth[h], atol=1e-6)
    W = scan.livox_truth[h] @ T[:3, :3].T + T[:3, 3]
    np.testing.assert_allclose(W, scan.world[h], atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(scan.raw[h], axis=1), scan.range_true[h], atol=1e-9)


def test_reflection_geometry_matches_design(quiet_scan):
    """Reflected rays leave ~105° from the axis; the swept band spans −34.5°…+3.9° (DESIGN §3)."""
    _, scan = quiet_scan
    rig = _quiet_rig()
    h = scan.hit & (scan.range_true > 8.0)
    far = scan.livox_truth[h] - np.array([rig.mirror_plane[3] / -rig.mirror_plane[0], 0, 0])
    ang = np.degrees(np.arccos(far[:, 0] / np.linalg.norm(far, axis=1)))
    assert 84.0 < ang.min() and ang.max() < 125.5


def test_range_noise_and_angular_noise_are_as_specified(parking):
    T = pose_from_tait_bryan(parking.stations["s2"])
    noisy = rigmod.RigConfig(angle_sigma_deg=0.0)
    scan = rigmod.scan_rig(parking, noisy, 0.0, 0.3, rigmod.static_pose(T), seed=5)
    h = scan.hit
    err = np.linalg.norm(scan.raw[h], axis=1) - scan.range_true[h]
    assert abs(err.std() - 0.02) < 0.001 and abs(err.mean()) < 0.001


def _sphere_scene(radius: float, reflectivity: float):
    """A sphere around the mirror: every ray meets it at (almost) normal incidence."""
    b = MeshBuilder()
    b.o3d_mesh(o3d.geometry.TriangleMesh.create_sphere(radius=radius, resolution=120), reflectivity, WALL,
               translate=(0.0, 0.0, 0.15))
    return b.build("sphere")


@pytest.mark.parametrize("refl, inside, outside", [(0.1 / 0.92 ** 2, 80.0, 100.0), (0.8 / 0.92 ** 2, 250.0, 270.0)])
def test_max_range_depends_on_reflectivity(refl, inside, outside):
    """90 m at 10 % and 260 m at 80 % apparent reflectivity (normal incidence)."""
    up = pose_from_tait_bryan([0, 0, 0, 0, np.radians(-90.0), 0])
    rig = _quiet_rig(occluded_sectors_deg=())
    near = rigmod.scan_rig(_sphere_scene(inside, refl), rig, 0.0, 0.05, rigmod.static_pose(up))
    far = rigmod.scan_rig(_sphere_scene(outside, refl), rig, 0.0, 0.05, rigmod.static_pose(up))
    # near: every ray that leaves the mirror returns; far: none does
    assert near.hit.sum() == near.stats["n_firings"] - near.stats["n_off_mirror"]
    # reported reflectivity: 150 for a 100 % diffuse target after the mirror's two reflections
    apparent = refl * 0.92 ** 2
    assert np.median(near.intensity[near.hit]) == pytest.approx(150 * apparent, abs=1.0)
    assert far.hit.sum() == 0


def test_occluded_sectors_have_no_returns(quiet_scan):
    T, scan = quiet_scan
    rig = _quiet_rig()
    d = scan.livox_truth[scan.hit] - np.array([0.15, 0, 0])
    az = np.degrees(np.arctan2(d[:, 2], d[:, 1])) % 360.0
    for centre, width in rig.occluded_sectors_deg:
        inside = np.abs((az - centre + 180) % 360 - 180) < width / 2 - 1.0  # 1° margin for the mirror offset
        assert inside.sum() == 0
    # and the sectors are really visible otherwise: a rig without pillars returns there
    free = rigmod.scan_rig(build_scene("parking"), _quiet_rig(occluded_sectors_deg=()), 0.0, 0.3,
                           rigmod.static_pose(T), seed=3)
    d = free.livox_truth[free.hit] - np.array([0.15, 0, 0])
    az = np.degrees(np.arctan2(d[:, 2], d[:, 1])) % 360.0
    assert (np.abs((az - 30.0 + 180) % 360 - 180) < 2.0).sum() > 100


def test_mirror_speed_and_ripple():
    rig = rigmod.RigConfig(rpm=120.0, rpm_ripple=0.01, ripple_per_rev=3.0)
    t = np.linspace(0, 10.0, 100001)
    th = rigmod.mirror_angle(rig, t)
    w = np.gradient(th, t)
    assert np.mean(w) == pytest.approx(2 * np.pi * 2.0, rel=1e-3)
    assert (w.max() - w.min()) / 2 / np.mean(w) == pytest.approx(0.01, rel=0.02)


def test_moving_pose_is_applied_per_point(parking):
    """With a pose that moves, each point uses the pose at its own time."""
    T0 = pose_from_tait_bryan(parking.stations["s2"])

    def pose_fn(t):
        T = np.repeat(T0[None], len(t), axis=0)
        T[:, 0, 3] += 0.5 * t  # 0.5 m/s along x
        return T

    rig = _quiet_rig()
    scan = rigmod.scan_rig(parking, rig, 0.0, 0.2, pose_fn, seed=1)
    h = scan.hit
    W = scan.livox_truth[h] @ T0[:3, :3].T + T0[:3, 3] + np.column_stack([0.5 * scan.t[h], 0 * scan.t[h], 0 * scan.t[h]])
    np.testing.assert_allclose(W, scan.world[h], atol=1e-6)


def test_scan_is_deterministic(parking):
    T = pose_from_tait_bryan(parking.stations["s2"])
    a = rigmod.scan_rig(parking, rigmod.RigConfig(), 0.0, 0.02, rigmod.static_pose(T), seed=9)
    b = rigmod.scan_rig(parking, rigmod.RigConfig(), 0.0, 0.02, rigmod.static_pose(T), seed=9)
    np.testing.assert_array_equal(a.raw, b.raw)
    c = rigmod.scan_rig(parking, dataclasses.replace(rigmod.RigConfig()), 0.0, 0.02, rigmod.static_pose(T), seed=10)
    assert not np.array_equal(a.raw, c.raw)


def test_consecutive_windows_partition_the_streams(parking):
    """A long run simulated window by window gives the same packets and encoder samples."""
    T = pose_from_tait_bryan(parking.stations["s2"])
    rig = rigmod.RigConfig()
    rig.clock.pps_lock_s = 0.05
    whole = rigmod.scan_rig(parking, rig, 0.0, 0.12, rigmod.static_pose(T), seed=1, encoder_margin_s=0.0)
    parts = [rigmod.scan_rig(parking, rig, a, b, rigmod.static_pose(T), seed=2 + i, encoder_margin_s=0.0)
             for i, (a, b) in enumerate(((0.0, 0.037), (0.037, 0.081), (0.081, 0.12)))]
    np.testing.assert_array_equal(np.concatenate([p.t for p in parts]), whole.t)
    for f in ("timestamp_type", "timestamp_ns", "send_time"):
        np.testing.assert_array_equal(np.concatenate([getattr(p.packets, f) for p in parts]), getattr(whole.packets, f))
    for f in ("seq", "time_us", "count", "flags"):
        np.testing.assert_array_equal(np.concatenate([getattr(p.encoder, f) for p in parts]), getattr(whole.encoder, f))
    assert set(np.unique(whole.packets.timestamp_type)) == {0, 4}
