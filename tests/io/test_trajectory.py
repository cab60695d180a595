"""TUM trajectories: round trip, evo's reader as the independent check, clear errors."""

from __future__ import annotations

import numpy as np
import pytest
from evo.tools import file_interface
from scipy.spatial.transform import Rotation

from toolkit.errors import InputError
from toolkit.io.trajectory import Trajectory, read_tum, write_tum


def _traj(n=50, seed=0):
    rng = np.random.default_rng(seed)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = Rotation.from_rotvec(rng.normal(0, 1.0, (n, 3))).as_matrix()
    poses[:, :3, 3] = rng.normal(0, 100, (n, 3))
    return Trajectory(1.7e9 + np.arange(n) * 0.1, poses)


def test_roundtrip_and_evo_reads_it(tmp_path):
    tr = _traj()
    path = write_tum(tmp_path / "t.txt", tr)
    back = read_tum(path)
    np.testing.assert_allclose(back.t, tr.t, atol=1e-9)
    np.testing.assert_allclose(back.poses, tr.poses, atol=1e-12)
    ev = file_interface.read_tum_trajectory_file(str(path))
    np.testing.assert_allclose(np.asarray(ev.poses_se3), tr.poses, atol=1e-9)
    np.testing.assert_allclose(ev.timestamps, tr.t, atol=1e-9)


def test_reads_evo_written_file(tmp_path):
    tr = _traj(seed=1)
    file_interface.write_tum_trajectory_file(str(tmp_path / "e.txt"), tr.to_evo())
    back = read_tum(tmp_path / "e.txt")
    np.testing.assert_allclose(back.poses, tr.poses, atol=1e-6)


def test_comments_commas_and_quaternion_normalisation(tmp_path):
    p = tmp_path / "c.txt"
    p.write_text("# t x y z qx qy qz qw\n\n0.0, 1, 2, 3, 0, 0, 0, 2\n0.5 1 2 3 0 0 0.7071068 0.7071068  # yaw 90\n")
    tr = read_tum(p)
    assert len(tr) == 2
    np.testing.assert_allclose(tr.poses[0, :3, :3], np.eye(3), atol=1e-12)
    np.testing.assert_allclose(tr.poses[1, :3, :3] @ [1, 0, 0], [0, 1, 0], atol=1e-6)


@pytest.mark.parametrize("body,msg", [
    ("0 1 2 3 0 0 0 1\n1 1 2 3 0 0 1\n", "line 2: expected 8 values"),
    ("0 1 2 3 0 0 0 1\n1 1 x 3 0 0 0 1\n", "line 2: not a number"),
    ("0 1 2 3 0 0 0 0\n", "line 1: zero quaternion"),
    ("1 1 2 3 0 0 0 1\n0 1 2 3 0 0 0 1\n", "line 2: timestamp goes backwards"),
    ("# only a comment\n", "no trajectory rows"),
])
def test_errors_name_the_line(tmp_path, body, msg):
    p = tmp_path / "bad.txt"
    p.write_text(body)
    with pytest.raises(InputError, match=msg):
        read_tum(p)
    with pytest.raises(InputError, match="not found"):
        read_tum(tmp_path / "missing.txt")


def test_write_tum_in_blocks_equals_one_block(tmp_path, monkeypatch):
    """Written block by block (a long trajectory's text is never held whole): the same bytes as
    formatting all rows at once, for a length that is not a multiple of the block; empty: empty."""
    import io as _io

    import toolkit.io.trajectory as tio

    rng = np.random.default_rng(2)
    n = 2 * 7 + 3
    poses = np.repeat(np.eye(4)[None], n, axis=0)
    poses[:, :3, 3] = rng.normal(size=(n, 3)) * 50
    poses[:, :3, :3] = Rotation.random(n, random_state=3).as_matrix()
    traj = Trajectory(1.7e9 + np.sort(rng.uniform(0, 100, n)), poses)
    monkeypatch.setattr(tio, "TUM_BLOCK_ROWS", 7)
    tio.write_tum(tmp_path / "t.txt", traj)
    whole = _io.StringIO()
    np.savetxt(whole, traj.to_tum_array(), fmt=["%.9f"] + ["%.17g"] * 7)
    assert (tmp_path / "t.txt").read_text() == whole.getvalue()
    tio.write_tum(tmp_path / "e.txt", Trajectory(np.zeros(0), np.zeros((0, 4, 4))))
    assert (tmp_path / "e.txt").read_text() == ""
