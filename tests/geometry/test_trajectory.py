"""The one trajectory type: old import names, TUM rows checked against evo, interpolation rules."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from toolkit.geometry import Trajectory


def _traj(n=20, seed=0):
    rng = np.random.default_rng(seed)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = Rotation.from_rotvec(rng.normal(0, 1.0, (n, 3))).as_matrix()
    poses[:, :3, 3] = rng.normal(0, 10, (n, 3))
    return Trajectory(np.arange(n) * 0.1, poses)


def test_every_old_name_is_the_one_type():
    from toolkit.io.trajectory import Trajectory as IoTrajectory
    from toolkit.unwarp import Trajectory as UnwarpTrajectory
    from toolkit.unwarp.trajectory import Trajectory as UnwarpModuleTrajectory

    assert IoTrajectory is Trajectory and UnwarpTrajectory is Trajectory and UnwarpModuleTrajectory is Trajectory
    assert Trajectory.from_tum_array == Trajectory.from_tum and Trajectory.to_tum_array is Trajectory.to_tum


def test_tum_rows_and_evo_agree():
    tr = _traj()
    rows = tr.to_tum()
    assert rows.shape == (20, 8) and np.all(rows[:, 7] >= 0)
    ev = tr.to_evo()  # evo builds its poses from our matrices; its quaternions are w-first
    np.testing.assert_allclose(ev.positions_xyz, rows[:, 1:4], atol=1e-12)
    q_wxyz = ev.orientations_quat_wxyz * np.sign(ev.orientations_quat_wxyz[:, :1])
    np.testing.assert_allclose(q_wxyz[:, [1, 2, 3, 0]], rows[:, 4:8], atol=1e-9)
    back = Trajectory.from_evo(ev)
    np.testing.assert_allclose(back.poses, tr.poses, atol=1e-12)
    np.testing.assert_allclose(Trajectory.from_tum(rows).poses, tr.poses, atol=1e-12)


def test_shared_timestamps_are_held_but_not_interpolated():
    tr = _traj(5)
    dup = Trajectory(np.array([0.0, 0.1, 0.1, 0.2, 0.3]), tr.poses)  # readers and evaluation see these
    assert len(dup) == 5
    with pytest.raises(ValueError, match="strictly increasing to interpolate"):
        dup.interpolate(np.array([0.05]))
    with pytest.raises(ValueError, match="times go backwards"):
        Trajectory(np.array([0.0, 0.2, 0.1, 0.3, 0.4]), tr.poses)
    with pytest.raises(ValueError, match="5 times but 4 poses"):
        Trajectory(np.arange(5.0), tr.poses[:4])


def test_assigning_poses_drops_the_interpolation_cache():
    tr = _traj(5)
    mid = tr.interpolate(np.array([0.05]))[0]
    shift = np.eye(4)
    shift[:3, :3] = Rotation.from_euler("z", 90, degrees=True).as_matrix()  # SLERP is left-invariant
    shift[:3, 3] = [1.0, 2.0, 3.0]
    tr.poses = np.einsum("ij,njk->nik", shift, tr.poses)
    np.testing.assert_allclose(tr.interpolate(np.array([0.05]))[0], shift @ mid, atol=1e-12)
