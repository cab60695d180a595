"""Scenes: sizes, the robot path is long, closed and free, features sit on real surfaces."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.errors import InputError
from toolkit.sim.scenes import PARKING_SIZE, TERRAIN_SIZE, build_scene, terrain_height


def test_npp_path_is_a_free_loop_over_200m():
    sc = build_scene("npp")
    p = sc.path
    assert np.allclose(p[0], p[-1])  # closed loop
    seg = np.diff(p, axis=0)
    length = np.linalg.norm(seg, axis=1)
    assert length.sum() >= 200.0
    # nothing stands on the path: rays along every segment at wheel and sensor height, and
    # offset by the robot's half width, hit nothing before the segment's end
    for z in (0.3, 1.0):
        for off in (-0.6, 0.0, 0.6):
            u = seg / length[:, None]
            n = np.column_stack([-u[:, 1], u[:, 0]])
            o = np.column_stack([p[:-1] + off * n, np.full(len(seg), z)])
            d = np.column_stack([u, np.zeros(len(seg))])
            dist, *_ = sc.cast(o, d)
            assert np.all(dist > length), (z, off)


def test_parking_is_a_closed_garage_and_features_are_surfaces():
    sc = build_scene("parking")
    L, W, H = PARKING_SIZE
    # from every station, rays in all directions hit something within the garage
    rng = np.random.default_rng(0)
    d = rng.normal(size=(5000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    for tb in sc.stations.values():
        dist, *_ = sc.cast(np.tile(tb[:3], (len(d), 1)), d)
        assert np.all(np.isfinite(dist)) and dist.max() < np.hypot(L, W) + 1
    centre = np.mean([sc.stations["s2"][:3], sc.stations["s3"][:3]], axis=0)
    for f in sc.features:
        lo, hi = np.array(f["box"][:3]), np.array(f["box"][3:])
        thin = int(np.argmin(hi - lo))
        c = (lo + hi) / 2
        o = c.copy()  # step out in front of the surface, on the stations' side
        o[thin] = lo[thin] - 1.0 if centre[thin] < c[thin] else hi[thin] + 1.0
        toward = np.zeros(3)
        toward[thin] = np.sign(c[thin] - o[thin])
        dist, *_ = sc.cast(o[None], toward[None])
        assert lo[thin] <= o[thin] + toward[thin] * dist[0] <= hi[thin], f["name"]


def test_terrain_heightfield():
    sc = build_scene("terrain")
    rng = np.random.default_rng(1)
    xy = rng.uniform(5, TERRAIN_SIZE - 5, (2000, 2))
    o = np.column_stack([xy, np.full(len(xy), 500.0)])
    dist, _, _, label = sc.cast(o, np.tile([0.0, 0.0, -1.0], (len(xy), 1)))
    ground = label == 2
    z = 500.0 - dist[ground]
    # 2 m mesh of a smooth surface: linear interpolation error only
    assert np.abs(z - terrain_height(xy[ground, 0], xy[ground, 1])).max() < 0.05
    assert ground.mean() > 0.8


def test_same_seed_same_scene_and_unknown_scene():
    a, b = build_scene("parking", seed=3), build_scene("parking", seed=3)
    np.testing.assert_array_equal(a.vertices, b.vertices)
    with pytest.raises(InputError):
        build_scene("moon")
