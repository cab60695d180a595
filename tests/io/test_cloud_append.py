"""Clouds written chunk by chunk (toolkit.io.clouds.append, issue 16): the same points and fields as
one `write_cloud` of the whole cloud, read back by the toolkit, laspy and Open3D, written atomically."""

from __future__ import annotations

import laspy
import numpy as np
import pytest

from toolkit.io.clouds import read_cloud, write_cloud
from toolkit.io.clouds.append import PLY_COUNT_DIGITS, appending_clouds, ply_vertex_count

SCHEMA = {"node_id": np.dtype(np.int32), "t": np.dtype(np.float64), "intensity": np.dtype(np.float64)}


def _chunks(seed: int = 0, sizes=(1000, 0, 2500, 7)):
    rng = np.random.default_rng(seed)
    out = []
    for k, n in enumerate(sizes):
        xyz = rng.uniform(-60.0, 60.0, (n, 3)) + [4.0e5, 5.6e6, 300.0]  # UTM-like: large offsets
        out.append((xyz, {"node_id": np.full(n, k, np.int32), "t": rng.uniform(1.7e9, 1.7e9 + 10, n),
                          "intensity": rng.uniform(0.0, 300.0, n)}))
    return out


def _whole(chunks):
    xyz = np.concatenate([c[0] for c in chunks])
    return xyz, {k: np.concatenate([c[1][k] for c in chunks]) for k in SCHEMA}


def test_appended_ply_and_laz_equal_the_whole_cloud(tmp_path):
    chunks = _chunks()
    paths = [tmp_path / "m.ply", tmp_path / "m.laz", tmp_path / "m.las"]
    with appending_clouds(paths, SCHEMA) as sink:
        for xyz, f in chunks:
            sink.append(xyz, f)
    xyz, fields = _whole(chunks)
    assert sink.count == len(xyz) == 3507
    ply = read_cloud(paths[0])
    np.testing.assert_array_equal(ply.xyz, xyz)  # float64 in the PLY: exact
    for k, v in fields.items():
        np.testing.assert_array_equal(ply.fields[k], v)
        assert ply.fields[k].dtype == v.dtype
    assert ply_vertex_count(paths[0]) == len(xyz)
    # the whole-cloud writer makes the same PLY body (the header differs in the count's width)
    write_cloud(tmp_path / "whole.ply", xyz, fields)
    np.testing.assert_array_equal(read_cloud(tmp_path / "whole.ply").xyz, ply.xyz)
    for p in paths[1:]:
        las = read_cloud(p)
        assert len(las) == len(xyz)
        assert np.abs(las.xyz - xyz).max() <= 0.5e-4 + 1e-9  # 1e-4 m steps
        for k, v in fields.items():
            np.testing.assert_array_equal(las.fields[k], v)
        raw = laspy.read(p)  # laspy itself: header counts and bounds, GPS time, the clipped intensity
        assert raw.header.point_count == len(xyz)
        np.testing.assert_allclose(raw.header.mins, xyz.min(axis=0), atol=1e-4)
        np.testing.assert_allclose(raw.header.maxs, xyz.max(axis=0), atol=1e-4)
        np.testing.assert_array_equal(np.asarray(raw.gps_time), fields["t"])
        np.testing.assert_array_equal(np.asarray(raw.intensity), np.clip(np.round(fields["intensity"]), 0, 65535))
        np.testing.assert_array_equal(np.asarray(raw.node_id), fields["node_id"])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.las", "m.laz", "m.ply", "whole.ply"]


def test_open3d_reads_the_patched_ply_header(tmp_path):
    import open3d as o3d

    chunks = _chunks(1, sizes=(300, 200))
    with appending_clouds([tmp_path / "m.ply"], SCHEMA) as sink:
        for xyz, f in chunks:
            sink.append(xyz, f)
    head = (tmp_path / "m.ply").read_bytes()[:200].decode("ascii", "replace")
    assert f"element vertex {500:0{PLY_COUNT_DIGITS}d}\n" in head
    pc = o3d.io.read_point_cloud(str(tmp_path / "m.ply"))
    np.testing.assert_allclose(np.asarray(pc.points), _whole(chunks)[0], rtol=0, atol=1e-9)


def test_empty_cloud_and_failure_leave_no_partial_file(tmp_path):
    with appending_clouds([tmp_path / "e.ply", tmp_path / "e.laz"], SCHEMA):
        pass
    assert len(read_cloud(tmp_path / "e.ply")) == 0 and laspy.read(tmp_path / "e.laz").header.point_count == 0
    (tmp_path / "old.ply").write_bytes(b"earlier content")
    with pytest.raises(ValueError, match="differ from the schema"):
        with appending_clouds([tmp_path / "old.ply", tmp_path / "new.laz"], SCHEMA) as sink:
            xyz, f = _chunks()[0]
            sink.append(xyz, f)
            sink.append(xyz, {"t": f["t"]})  # a chunk without every field
    assert (tmp_path / "old.ply").read_bytes() == b"earlier content"  # the earlier file untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == ["e.laz", "e.ply", "old.ply"]  # no temporary left


def test_a_point_beyond_the_las_range_is_an_error(tmp_path):
    xyz, f = _chunks(sizes=(10,))[0]
    with pytest.raises(ValueError, match="beyond int32 steps"):
        with appending_clouds([tmp_path / "far.laz"], SCHEMA) as sink:
            sink.append(xyz, f)
            sink.append(xyz + [3.0e5, 0.0, 0.0], f)  # 300 km away from the first chunk's offset
    assert not list(tmp_path.iterdir())


@pytest.mark.slow
def test_cloudcompare_reads_the_appended_ply(tmp_path):
    """An independent reader: CloudCompare (headless) loads the patched-count PLY and exports the
    same points (it holds coordinates as float32 around a shift: compared to 1e-4 m)."""
    import shutil
    import subprocess

    if not (shutil.which("CloudCompare") and shutil.which("xvfb-run")):
        pytest.skip("CloudCompare or xvfb-run not installed")
    chunks = _chunks(2, sizes=(1500, 1500, 1500))
    with appending_clouds([tmp_path / "m.ply"], SCHEMA) as sink:
        for xyz, f in chunks:
            sink.append(xyz - [4.0e5, 5.6e6, 0.0], f)  # local coordinates: CloudCompare asks about a shift otherwise
    subprocess.run(["xvfb-run", "-a", "CloudCompare", "-SILENT", "-O", "m.ply", "-C_EXPORT_FMT", "ASC", "-PREC", "12",
                    "-SAVE_CLOUDS"], cwd=tmp_path, check=True, timeout=300, capture_output=True)
    (asc,) = tmp_path.glob("m_*.asc")
    got = np.loadtxt(asc, ndmin=2)
    xyz, _ = _whole(chunks)
    assert got.shape[0] == len(xyz) == 4500
    np.testing.assert_allclose(got[:, :3], xyz - [4.0e5, 5.6e6, 0.0], rtol=0, atol=1e-4)
