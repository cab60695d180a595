"""The per-node gravity priors in blocks of samples (issue 16: no whole-run temporaries late in a
run) give the same bits as the whole run at once, in a peak memory that does not scale with it."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from toolkit.geometry.trajectory import Trajectory
from toolkit.mapping import pipeline
from toolkit.mapping.pipeline import _node_blocks, accelerometer_gravity, windowed_gravity


def _run(n: int, seed: int = 0) -> tuple[Trajectory, np.ndarray, np.ndarray]:
    """A turning, rocking 100 Hz trajectory of `n` samples, its accelerometer and node starts."""
    rng = np.random.default_rng(seed)
    t = 100.0 + np.arange(n) * 0.01
    yaw = 0.02 * (t - t[0]) + 0.3 * np.sin(0.05 * t)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = Rotation.from_euler("zyx", np.column_stack([yaw, 0.01 * np.sin(t), 0.01 * np.cos(t)])).as_matrix()
    poses[:, 0, 3], poses[:, 1, 3] = 30 * np.cos(yaw), 30 * np.sin(yaw)
    traj = Trajectory(t, poses)
    f = Rotation.from_matrix(poses[:, :3, :3]).inv().apply(np.tile([0.0, 0.0, 9.81], (n, 1)))
    return traj, f + rng.normal(0.0, 0.05, (n, 3)), np.linspace(t[0], t[-1], max(n // 400, 3), endpoint=False)


def _whole_accelerometer(ts, f, traj, node_t, floor_deg=0.02, d=0.25):
    """The accelerometer priors computed on all samples at once (the formula before the blocks)."""
    ok = (ts >= traj.t[0] + d) & (ts <= traj.t[-1] - d)
    ts, f = ts[ok], f[ok]

    def pos(x):
        return traj.rotation_translation_at(x)[1]

    acc = (pos(ts + d) - 2.0 * pos(ts) + pos(ts - d)) / d**2
    g_s = f - traj.rotation_translation_at(ts)[0].inv().apply(acc)
    ends = np.r_[node_t[1:], float(traj.t[-1])]
    k = np.searchsorted(node_t, ts, side="right") - 1
    keep = (k >= 0) & (ts < ends[np.clip(k, 0, len(node_t) - 1)]) & (ts <= traj.t[-1])
    k, ts, g_s = k[keep], ts[keep], g_s[keep]
    g_s = g_s / np.linalg.norm(g_s, axis=1, keepdims=True)
    r_n, _ = traj.rotation_translation_at(node_t)
    g_n = (r_n[k].inv() * traj.rotation_translation_at(ts)[0]).apply(g_s)
    n = len(node_t)
    count = np.bincount(k, minlength=n)
    sums = np.stack([np.bincount(k, weights=g_n[:, c], minlength=n) for c in range(3)], axis=1)
    mean = sums / np.linalg.norm(sums, axis=1, keepdims=True)
    dev = np.linalg.norm(g_n - mean[k], axis=1) ** 2
    scatter = np.sqrt(np.bincount(k, weights=dev, minlength=n) / np.maximum(count, 1) / 2.0)
    return mean, np.maximum(scatter / np.sqrt(np.maximum(count, 1)), np.radians(floor_deg))


def test_blocks_give_the_bits_of_the_whole_run(monkeypatch):
    traj, f, node_t = _run(6007)
    whole = _whole_accelerometer(traj.t, f, traj, node_t)
    monkeypatch.setattr(pipeline, "GRAVITY_BLOCK", 97)  # blocks far shorter than a node (~400 samples)
    g, sigma = accelerometer_gravity(traj.t, f, traj, node_t)
    np.testing.assert_array_equal(g, whole[0])
    np.testing.assert_array_equal(sigma, whole[1])
    monkeypatch.setattr(pipeline, "GRAVITY_BLOCK", 1000)  # and longer than one
    np.testing.assert_array_equal(accelerometer_gravity(traj.t, f, traj, node_t)[0], whole[0])


def test_windowed_gravity_blocks(monkeypatch):
    traj, _, node_t = _run(4001, seed=1)
    tilt = Rotation.from_rotvec(np.random.default_rng(2).normal(0.0, 0.01, (len(traj), 3))).as_matrix()
    att_poses = traj.poses.copy()
    att_poses[:, :3, :3] = att_poses[:, :3, :3] @ tilt
    att = Trajectory(traj.t, att_poses)
    whole = windowed_gravity(att, traj, node_t, 0.5, 2.0)
    monkeypatch.setattr(pipeline, "GRAVITY_BLOCK", 53)
    got = windowed_gravity(att, traj, node_t, 0.5, 2.0)
    np.testing.assert_array_equal(got[0], whole[0])
    np.testing.assert_array_equal(got[1], whole[1])


def test_node_blocks_cut_where_the_node_changes():
    k = np.repeat(np.arange(6), [5, 1, 40, 3, 3, 7])
    cuts = list(_node_blocks(k, 4))
    assert cuts[0].start == 0 and cuts[-1].stop == len(k)
    assert all(a.stop == b.start for a, b in zip(cuts, cuts[1:], strict=False))
    for s in cuts:  # no node is split between two blocks
        assert s.stop == len(k) or k[s.stop - 1] != k[s.stop]
    assert [k[s.start] for s in cuts] == [0, 1, 2, 3, 4, 5]  # node 2 (40 samples) in one block of its own
    shuffled = np.random.default_rng(0).permutation(k)  # any order: the slices still cover every sample once
    got = list(_node_blocks(shuffled, 4))
    assert got[0].start == 0 and got[-1].stop == len(k) and all(s.stop > s.start for s in got)
    assert all(a.stop == b.start for a, b in zip(got, got[1:], strict=False))


@pytest.mark.parametrize("n", [100_000])
def test_peak_memory_of_the_accelerometer_priors(n):
    # 1000 s at 100 Hz. All samples at once took 27.8 MiB of temporaries (tracemalloc, ~290 B a
    # sample: 100 MiB for 1 h, late in the run, on top of everything else); in blocks 10.8 MiB,
    # of which ~6 MiB the blocks' own temporaries and ~80 B a sample the filtered samples, node
    # indices and node-frame vectors
    traj, f, node_t = _run(n)
    traj._quats, traj._segments  # noqa: B018 - the trajectory's caches exist before the run's priors
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        accelerometer_gravity(traj.t, f, traj, node_t)
        peak = tracemalloc.get_traced_memory()[1] - base
    finally:
        tracemalloc.stop()
    assert peak < 14 * 2**20, f"{peak / 2**20:.1f} MiB"
    assert peak < 140 * n, f"{peak / n:.0f} B per sample"
