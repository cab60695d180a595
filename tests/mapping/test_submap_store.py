"""Submaps on disk (issue 16: memory flat in run length): the same submaps as in memory, and a
builder whose peak memory does not grow with the number of submaps."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from toolkit.mapping.pipeline import redeskew
from toolkit.mapping.submaps import StoredSubmap, SubmapBuilder
from toolkit.unwarp import Trajectory

#: memory measured over many submaps: the whole module is left out of `make test-fast`
pytestmark = pytest.mark.slow

RATE = 40_000  # points per second
CHUNK_S = 0.5


def _run(seconds: float) -> Trajectory:
    """1 m/s along x with a slow yaw: one 1.5 m submap every 1.5 s."""
    t = np.arange(0.0, seconds + 1.0, 0.01)
    poses = np.tile(np.eye(4), (len(t), 1, 1))
    yaw = 0.02 * t
    poses[:, 0, 0], poses[:, 0, 1], poses[:, 1, 0], poses[:, 1, 1] = np.cos(yaw), -np.sin(yaw), np.sin(yaw), np.cos(yaw)
    poses[:, 0, 3] = t
    return Trajectory(t, poses)


def _chunks(seconds: float, seed: int = 0):
    rng = np.random.default_rng(seed)
    n = int(RATE * CHUNK_S)
    for t0 in np.arange(0.0, seconds, CHUNK_S):
        yield rng.uniform(-10.0, 10.0, (n, 3)), np.sort(rng.uniform(t0, t0 + CHUNK_S, n)), rng.uniform(0, 1, n)


def _build(seconds: float, store=None, voxel_m: float = 0.2, intensity: bool = True):
    ext = np.eye(4)
    ext[:3, 3] = [0.1, 0.0, 0.8]
    b = SubmapBuilder(_run(seconds), 1.5, ext, voxel_m=voxel_m, store=store)
    for p, t, i in _chunks(seconds):
        b.add(p, t, i.astype(np.float32) if intensity else None)
    return b.finish()


def test_stored_submaps_equal_the_in_memory_ones(tmp_path):
    mem = _build(12.0)
    disk = _build(12.0, tmp_path / "store")
    assert len(mem) == len(disk) >= 7
    assert all(isinstance(s, StoredSubmap) for s in disk)
    for a, b in zip(mem, disk, strict=True):
        assert (a.id, a.t0, len(a)) == (b.id, b.t0, len(b))
        np.testing.assert_array_equal(a.pose, b.pose)
        np.testing.assert_array_equal(a.points, b.points)
        np.testing.assert_array_equal(a.times, b.times)
        np.testing.assert_array_equal(a.intensity, b.intensity)
        assert a.intensity.dtype == b.intensity.dtype == np.float32 and len(a.intensity) == len(a)
        assert a.intensity_dtype() == b.intensity_dtype() == np.float32
        for v in (0.0, 0.5):
            np.testing.assert_array_equal(np.asarray(a.cloud(v).points), np.asarray(b.cloud(v).points))
            np.testing.assert_array_equal(np.asarray(a.cloud(v).points), np.asarray(b.cloud(v).points))  # cached
    # no part file is left behind, only the finished submaps (and their cached clouds)
    assert not list((tmp_path / "store").glob("part_*"))
    # a second unwarping with a graph solution: the same points, still on disk
    initial = np.stack([s.pose for s in mem])
    moved = initial.copy()
    moved[:, 1, 3] += 0.01 * np.arange(len(mem))
    rm, rd = redeskew(mem, initial, moved), redeskew(disk, initial, moved)
    assert all(isinstance(s, StoredSubmap) for s in rd)
    for a, b, c in zip(rm, rd, mem, strict=True):
        np.testing.assert_array_equal(a.points, b.points)
        np.testing.assert_array_equal(b.intensity, c.intensity)  # the intensities move with their points
        np.testing.assert_array_equal(a.pose, b.pose)
        np.testing.assert_array_equal(np.asarray(a.cloud(0.5).points), np.asarray(b.cloud(0.5).points))


def test_intensity_kept_only_where_every_chunk_has_it(tmp_path):
    """The intensity of a point follows it through unwarping, voxel filter and disk; without
    intensities the submaps have none."""
    for store in (None, tmp_path / "s"):
        subs = _build(6.0, store, voxel_m=0.0)
        chunks = list(_chunks(6.0))
        t_all = np.concatenate([t for _, t, _ in chunks])
        i_all = np.concatenate([i for _, _, i in chunks]).astype(np.float32)
        for s in subs:  # times are unique here: each point's intensity is the one it came with
            np.testing.assert_array_equal(s.intensity, i_all[np.searchsorted(t_all, s.times)])
        assert sum(len(s) for s in subs) == len(t_all)
        assert all(s.intensity is None and s.intensity_dtype() is None
                   for s in _build(6.0, None if store is None else tmp_path / "n", intensity=False))


def _peak_bytes(seconds: float, store) -> int:
    tracemalloc.start()
    try:
        subs = _build(seconds, store, voxel_m=0.0, intensity=False)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert len(subs) >= seconds / 1.5 - 1
    return peak


def test_builder_memory_does_not_grow_with_the_number_of_submaps(tmp_path):
    short, long = 15.0, 45.0  # 10 and 30 submaps, 1.2 MB of points each
    disk_short = _peak_bytes(short, tmp_path / "a")
    disk_long = _peak_bytes(long, tmp_path / "b")
    assert disk_long < 1.3 * disk_short, (disk_short, disk_long)
    # the in-memory builder holds every submap: the same runs show the growth the store removes
    mem_short, mem_long = _peak_bytes(short, None), _peak_bytes(long, None)
    assert mem_long > 2.0 * mem_short, (mem_short, mem_long)
    assert disk_long < mem_long / 4
