"""Initial poses per scan: TUM (by time), KITTI (by line), IMM XML (column-major, by name)."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.errors import InputError
from toolkit.geometry.tait_bryan import pose_from_tait_bryan
from toolkit.io.poses import read_imm_xml, read_initial_poses


def _poses(n: int) -> np.ndarray:
    rng = np.random.default_rng(1)
    return np.stack([pose_from_tait_bryan(np.r_[rng.normal(size=3) * 5, rng.normal(size=3) * 0.5]) for _ in range(n)])


def test_kitti(tmp_path):
    T = _poses(4)
    p = tmp_path / "poses.txt"
    np.savetxt(p, T[:, :3, :].reshape(4, 12))
    np.testing.assert_allclose(read_initial_poses(p, 4), T, atol=1e-12)
    with pytest.raises(InputError, match="4 poses for 5 scans"):
        read_initial_poses(p, 5)


def test_tum_by_time(tmp_path):
    from toolkit.io.trajectory import Trajectory, write_tum

    T = _poses(5)
    write_tum(tmp_path / "p.txt", Trajectory(np.arange(5) * 1.0, T))
    got = read_initial_poses(tmp_path / "p.txt", 3, times=np.array([1.0, 3.01, 4.0]))
    np.testing.assert_allclose(got, T[[1, 3, 4]], atol=1e-6)
    with pytest.raises(InputError, match="no pose within"):
        read_initial_poses(tmp_path / "p.txt", 1, times=np.array([2.5]))


def test_imm_xml_column_major_by_name(tmp_path):
    T = _poses(3)
    body = "".join(f"<scan{k:03d}><Affine><Type>matrix4f</Type><Data>{' '.join(f'{v:.17g}' for v in T[k].T.ravel())} "
                   f"</Data></Affine><cloudname>scan{k:03d}.pcd</cloudname></scan{k:03d}>" for k in range(3))
    p = tmp_path / "model.xml"
    p.write_text(f'<?xml version="1.0"?><Model><Transformations>{body}</Transformations></Model>')
    names, got = read_imm_xml(p)
    assert names == ["scan000.pcd", "scan001.pcd", "scan002.pcd"]
    np.testing.assert_allclose(got, T, atol=1e-12)
    got = read_initial_poses(p, 2, names=["scan002.pcd", "scan000.pcd"])
    np.testing.assert_allclose(got, T[[2, 0]], atol=1e-9)
    with pytest.raises(InputError, match="no pose for scan x.pcd"):
        read_initial_poses(p, 1, names=["x.pcd"])


def test_real_imm_xml(realdata):
    p = realdata / "imm" / "model_processed_pointXYZIRNL.xml"
    if not p.is_file():
        pytest.skip(f"{p} not available")
    names, T = read_imm_xml(p)
    assert len(T) == 66 and names[0] == "scan000.pcd"
    # first pose of the file: heading 164.2° (column-major: first column (-0.962, 0.272, 0)), at (-9.998, 16.320, 0.4)
    np.testing.assert_allclose(T[0, :3, 3], [-9.99799, 16.3198, 0.4])
    assert np.degrees(np.arctan2(T[0, 1, 0], T[0, 0, 0])) == pytest.approx(164.24, abs=0.05)
