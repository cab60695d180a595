"""Scan-folder reader: natural file-name order, times.txt or index × period, every format."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.errors import InputError
from toolkit.io.clouds import write_cloud
from toolkit.io.scans import ScanFolder, natural_key, read_kitti_bin


def _scan(k: int) -> np.ndarray:
    rng = np.random.default_rng(k)
    return rng.normal(size=(50 + k, 3)) * 10.0


def test_natural_order_and_period(tmp_path):
    for k in (10, 2, 1, 0):
        write_cloud(tmp_path / f"scan{k}.pcd", _scan(k))
    f = ScanFolder(tmp_path, scan_period_s=0.5)
    assert [p.name for p in f.files] == ["scan0.pcd", "scan1.pcd", "scan2.pcd", "scan10.pcd"]
    np.testing.assert_allclose(f.times, [0.0, 0.5, 1.0, 1.5])
    pts, t = f[3]
    np.testing.assert_allclose(pts, _scan(10), atol=1e-5)  # PCD stores float32
    assert t == 1.5
    assert natural_key("a2b") < natural_key("a10b")


def test_times_file(tmp_path):
    for k in range(3):
        write_cloud(tmp_path / f"s{k}.ply", _scan(k))
    (tmp_path / "times.txt").write_text("100.0\n100.25\n101.0\n")
    f = ScanFolder(tmp_path)
    np.testing.assert_allclose(f.times, [100.0, 100.25, 101.0])
    assert [len(p) for p, _ in f] == [50, 51, 52]
    (tmp_path / "times.txt").write_text("1\n2\n")
    with pytest.raises(InputError, match="2 times for 3 scans"):
        ScanFolder(tmp_path)
    (tmp_path / "times.txt").write_text("1\n3\n2\n")
    with pytest.raises(InputError, match="line 3: times must increase"):
        ScanFolder(tmp_path)


def test_kitti_bin_and_las(tmp_path):
    a = np.column_stack([_scan(0), np.arange(50)]).astype("<f4")
    a.tofile(tmp_path / "000000.bin")
    xyz, r = read_kitti_bin(tmp_path / "000000.bin")
    np.testing.assert_array_equal(xyz, a[:, :3].astype(np.float64))
    np.testing.assert_array_equal(r, np.arange(50))
    (tmp_path / "000001.bin").write_bytes(b"\0" * 17)
    with pytest.raises(InputError, match="16-byte records"):
        ScanFolder(tmp_path)[1]
    las = tmp_path / "las"
    las.mkdir()
    write_cloud(las / "a1.laz", _scan(1))
    write_cloud(las / "a0.las", _scan(0))
    f = ScanFolder(las)
    assert [p.name for p in f.files] == ["a0.las", "a1.laz"]
    np.testing.assert_allclose(f[1][0], _scan(1), atol=1e-3)  # LAS scale 1 mm


def test_errors(tmp_path):
    with pytest.raises(InputError, match="not found"):
        ScanFolder(tmp_path / "missing")
    with pytest.raises(InputError, match="no scans"):
        ScanFolder(tmp_path)
    write_cloud(tmp_path / "a.pcd", _scan(0))
    write_cloud(tmp_path / "b.ply", _scan(1))
    with pytest.raises(InputError, match="several formats"):
        ScanFolder(tmp_path)
    with pytest.raises(InputError, match="scan-period"):
        ScanFolder(tmp_path, scan_period_s=0.0)


def test_real_imm_folder(realdata):
    d = realdata / "imm" / "data_processed"
    if not d.is_dir():
        pytest.skip(f"{d} not available")
    f = ScanFolder(d)
    assert len(f) == 66 and f.files[0].name == "scan000.pcd" and f.files[-1].name == "scan065.pcd"
    pts, t = f[0]
    assert 34_000 <= len(pts) <= 70_000 and t == 0.0


def test_a_quirk_of_every_scan_is_said_three_times_and_counted(tmp_path, caplog):
    # five PCDs with bytes after their last point, each read twice (odometry, then nodes): the
    # reader's warning shows for the first three only, the count is in `reader_warnings`
    from toolkit.io.scans import SHOWN_READER_WARNINGS

    for k in range(5):
        write_cloud(tmp_path / f"s{k}.pcd", np.random.default_rng(k).uniform(-5, 5, (50, 3)))
        with open(tmp_path / f"s{k}.pcd", "ab") as f:
            f.write(b"\0" * 12)
    folder = ScanFolder(tmp_path)
    with caplog.at_level("WARNING"):
        for _ in range(2):
            for k in range(len(folder)):
                assert len(folder[k][0]) == 50 and len(folder.read(k)[0]) == 50
    said = [r.getMessage() for r in caplog.records if "bytes after the last PCD point" in r.getMessage()]
    assert len(said) == SHOWN_READER_WARNINGS + 1 and "s0.pcd" in said[0]
    assert "s3.pcd" in said[-1] and "further reader warnings of this folder are counted" in said[-1]
    assert folder.reader_warnings() == ["5 of 5 scans: 12 bytes after the last PCD point ignored (first: s0.pcd)"]
    # the filter is gone after each read: a cloud read outside the folder still warns
    from toolkit.io.clouds import read_cloud

    caplog.clear()
    with caplog.at_level("WARNING"):
        read_cloud(tmp_path / "s4.pcd")
    assert any("s4.pcd: 12 bytes after" in r.getMessage() for r in caplog.records)
