"""TLS ground truth: Z+F IMAGER 5010-like range noise (1 mm + 10 ppm) and station merging."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from toolkit.sim import tls
from toolkit.sim.scenes import WALL, MeshBuilder


def _sphere(radius: float, reflectivity: float):
    b = MeshBuilder()
    b.o3d_mesh(o3d.geometry.TriangleMesh.create_sphere(radius=radius, resolution=60), reflectivity, WALL)
    return b.build("sphere")


@pytest.mark.parametrize("radius", [20.0, 120.0])
def test_range_noise_is_1mm_plus_10ppm(radius):
    scene = _sphere(radius, 0.3)  # 30 %: the reflectivity factor is 1
    cfg = tls.TlsConfig(step_deg=1.0)
    xyz, refl = tls.scan_station(scene, (0.0, 0.0, 0.0), cfg, np.random.default_rng(0))
    r = np.linalg.norm(xyz, axis=1)
    dist, *_ = scene.cast(np.zeros_like(xyz), xyz / r[:, None])  # the surface along the measured beam
    err = r - dist
    assert err.std() == pytest.approx(0.001 + 10e-6 * radius, rel=0.1)
    assert abs(err.mean()) < 2e-4


def test_merged_stations_carry_small_registration_errors():
    scene = _sphere(30.0, 0.3)
    cfg = tls.TlsConfig(step_deg=1.5)
    cloud = tls.simulate_tls(scene, [(0.0, 0.0, 0.0), (2.0, 1.0, 0.5)], cfg, voxel_m=0.0, seed=1)
    assert np.allclose(cloud.registration_errors[0], np.eye(4))
    E = cloud.registration_errors[1]
    assert 0 < np.linalg.norm(E[:3, 3]) < 0.01
    assert set(np.unique(cloud.station)) == {0, 1}
    thinned = tls.simulate_tls(scene, [(0.0, 0.0, 0.0)], cfg, voxel_m=0.5, seed=1)
    keys = np.floor(thinned.xyz / 0.5).astype(np.int64)
    assert len(np.unique(keys, axis=0)) == len(keys)  # one point per voxel
