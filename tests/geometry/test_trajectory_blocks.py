"""The whole-trajectory conversions in blocks (issue 16): the same values as one conversion of
all poses, and temporaries that stay a few MiB however long the trajectory is."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from toolkit.geometry import trajectory as trajectory_module
from toolkit.geometry.trajectory import Trajectory, pose_matrices


def _rows(n: int, seed: int = 0) -> np.ndarray:
    """TUM rows of a wandering trajectory whose quaternions change sign at random."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.01
    q = Rotation.from_rotvec(np.cumsum(rng.normal(0.0, 0.05, (n, 3)), axis=0)).as_quat()
    q *= rng.choice([-1.0, 1.0], (n, 1))
    return np.column_stack([t, np.cumsum(rng.normal(0.0, 0.01, (n, 3)), axis=0), q])


def test_blocks_equal_one_conversion(monkeypatch):
    rows = _rows(1003)
    monkeypatch.setattr(trajectory_module, "BLOCK", 97)  # blocks that do not divide the length
    traj = Trajectory.from_tum(rows)
    whole = np.tile(np.eye(4), (len(rows), 1, 1))
    whole[:, :3, :3] = Rotation.from_quat(rows[:, 4:8]).as_matrix()
    whole[:, :3, 3] = rows[:, 1:4]
    np.testing.assert_array_equal(traj.poses, whole)
    np.testing.assert_array_equal(traj.t, rows[:, 0])
    assert not np.shares_memory(traj.t, rows)  # the rows are not kept alive by the times
    steps = np.linalg.norm(np.diff(whole[:, :3, 3], axis=0), axis=1)
    np.testing.assert_array_equal(traj.travelled_distance(), np.concatenate([[0.0], np.cumsum(steps)]))
    q = Rotation.from_matrix(whole[:, :3, :3]).as_quat()
    q[np.cumsum(np.r_[0, np.einsum("ij,ij->i", q[1:], q[:-1]) < 0]) % 2 == 1] *= -1
    np.testing.assert_array_equal(traj._quats, q)
    assert np.all(np.einsum("ij,ij->i", traj._quats[1:], traj._quats[:-1]) >= 0)  # one hemisphere
    np.testing.assert_array_equal(pose_matrices(np.zeros((0, 3)), np.zeros((0, 4))), np.zeros((0, 4, 4)))
    assert Trajectory.from_tum(rows[:1]).travelled_distance().tolist() == [0.0]


@pytest.mark.parametrize("n", [200_000])
def test_conversions_hold_no_whole_run_temporaries(n):
    # 2000 s at 100 Hz: all poses at once, SciPy's conversions took ~200 B of temporaries per
    # pose (from_tum 34.9 MiB, the knot quaternions 43.0 MiB, tracemalloc); per block ~4 MiB
    rows = _rows(n)
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        traj = Trajectory.from_tum(rows)
        held = tracemalloc.get_traced_memory()[0] - base
        from_tum_peak = tracemalloc.get_traced_memory()[1] - base - held
        tracemalloc.reset_peak()
        base = tracemalloc.get_traced_memory()[0]
        q = traj._quats
        quat_peak = tracemalloc.get_traced_memory()[1] - base - q.nbytes
        tracemalloc.reset_peak()
        base = tracemalloc.get_traced_memory()[0]
        d = traj.travelled_distance()
        dist_peak = tracemalloc.get_traced_memory()[1] - base - d.nbytes
    finally:
        tracemalloc.stop()
    assert held <= 136 * n + 2**16  # the times and the 4x4 poses, not the rows
    assert from_tum_peak < 8 * 2**20, f"{from_tum_peak / 2**20:.1f} MiB"
    assert quat_peak < 8 * 2**20, f"{quat_peak / 2**20:.1f} MiB"
    assert dist_peak < 4 * 2**20, f"{dist_peak / 2**20:.1f} MiB"
