"""Cloud file I/O: round trips for every format, the real Livox PCD, malformed input."""

from __future__ import annotations

import struct
import warnings

import numpy as np
import pytest

from toolkit.errors import InputError, PartialInputWarning
from toolkit.io.clouds import (
    CLOUD_EXTENSIONS,
    Cloud,
    iter_cloud_chunks,
    lzf_compress,
    lzf_decompress,
    read_cloud,
    write_cloud,
)


@pytest.fixture(scope="module")
def sample():
    rng = np.random.default_rng(7)
    n = 5000
    xyz = rng.normal(size=(n, 3)) * 40.0 + [512.25, -1300.5, 87.0]
    fields = {
        "intensity": rng.integers(0, 256, n).astype(np.float64),
        "distance": rng.random(n) * 80.0,
        "submap_id": rng.integers(0, 12, n).astype(np.int32),
        "t": 1000.0 + np.sort(rng.random(n)) * 10.0,
    }
    return xyz, fields


def _xyz_tol(ext: str, xyz: np.ndarray) -> float:
    if ext in (".las", ".laz"):
        return 0.5e-4 + 1e-9  # default LAS resolution 0.1 mm
    if ext == ".pcd":  # float32 coordinates by default (PCL convention)
        return float(np.abs(xyz).max()) * 2.0**-24
    if ext == ".e57":  # pye57 stores float32 coordinates relative to the scan pose
        span = np.abs(xyz - (xyz.min(0) + xyz.max(0)) / 2).max()
        return float(span) * 2.0**-23 * 2
    return 0.0


@pytest.mark.parametrize("ext", CLOUD_EXTENSIONS)
def test_round_trip_every_format(tmp_path, sample, ext):
    xyz, fields = sample
    path = tmp_path / f"cloud{ext}"
    crs = "EPSG:32633" if ext in (".las", ".laz") else None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        write_cloud(path, xyz, fields, crs=crs)
    c = read_cloud(path)
    assert len(c) == len(xyz)
    assert c.xyz.dtype == np.float64
    np.testing.assert_allclose(c.xyz, xyz, rtol=0, atol=_xyz_tol(ext, xyz))
    kept = ["intensity"] if ext == ".e57" else list(fields)
    for k in kept:
        assert k in c.fields, f"{ext} lost field {k}"
        np.testing.assert_array_equal(np.asarray(c.fields[k], dtype=np.float64), fields[k])
    if ext in (".las", ".laz"):
        assert c.crs == "EPSG:32633"
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # no temporary left behind


@pytest.mark.parametrize("kind", ["ascii", "binary", "binary_compressed"])
def test_pcd_data_kinds_keep_types_and_vector_fields(tmp_path, sample, kind):
    xyz, fields = sample
    n = len(xyz)
    extra = {
        **fields,
        "ring": (np.arange(n) % 16).astype(np.uint8),
        "normal": np.random.default_rng(3).normal(size=(n, 3)).astype(np.float32),
        "zeros": np.zeros(n, dtype=np.float32),
    }
    path = tmp_path / f"{kind}.pcd"
    write_cloud(path, xyz, extra, pcd_data=kind, pcd_xyz_dtype="float64")
    assert f"DATA {kind}" in path.read_bytes()[:600].decode("ascii", "replace")
    c = read_cloud(path)
    np.testing.assert_array_equal(c.xyz, xyz)
    for k, v in extra.items():
        assert c.fields[k].dtype == v.dtype
        np.testing.assert_array_equal(c.fields[k], v)


def _hand_pcd(header_lines: list[str], body: bytes) -> bytes:
    return ("\n".join(header_lines) + "\n").encode() + body


def test_pcd_reader_against_handmade_binary(tmp_path):
    """Independent file built with struct: padding field, COUNT 2, WIDTH/HEIGHT inconsistent."""
    rows = [
        (1.5, -2.25, 3.0, 7, 0, 0.5, 0.25),
        (4.0, 5.0, -6.5, 255, 0, -1.0, 2.0),
        (0.0, 0.0, 1e3, 3, 0, 9.0, 8.0),
    ]
    body = b"".join(struct.pack("<fffB3xff", *r[:4], *r[5:]) for r in rows)
    hdr = [
        "# .PCD v0.7",
        "VERSION .7",
        "FIELDS x y z intensity _ uv",
        "SIZE 4 4 4 1 1 4",
        "TYPE F F F U U F",
        "COUNT 1 1 1 1 3 2",
        "WIDTH 0",
        "HEIGHT 0",
        "VIEWPOINT 0 0 0 1 0 0 0",
        "POINTS 3",
        "DATA binary",
    ]
    p = tmp_path / "hand.pcd"
    p.write_bytes(_hand_pcd(hdr, body))
    c = read_cloud(p)
    np.testing.assert_array_equal(c.xyz, [r[:3] for r in rows])
    np.testing.assert_array_equal(c.fields["intensity"], [r[3] for r in rows])
    np.testing.assert_array_equal(c.fields["uv"], [r[5:] for r in rows])
    assert set(c.fields) == {"intensity", "uv"}  # padding dropped
    dup = tmp_path / "dup.pcd"
    dup.write_bytes(_hand_pcd(["FIELDS x y z t t", "SIZE 4 4 4 4 4", "TYPE F F F F F", "POINTS 1", "DATA binary"],
                              struct.pack("<5f", 1, 2, 3, 4, 5)))  # fmt: skip
    assert {k: v.tolist() for k, v in read_cloud(dup).fields.items()} == {"t": [4.0], "t_4": [5.0]}


def test_lzf_known_stream_and_round_trip():
    # literal 'a' + back reference (length 9, distance 1) → ten 'a', then literal "bc"
    stream = bytes([0x00]) + b"a" + bytes([0xE0, 0x00, 0x00]) + bytes([0x01]) + b"bc"
    assert lzf_decompress(stream, 12) == b"a" * 10 + b"bc"
    rng = np.random.default_rng(0)
    raw = (
        b"\x00" * 1000
        + rng.bytes(77)
        + b"\x07" * 265
        + b"xy" * 40
        + b"\x01" * 3
        + b"\x02" * 8
        + rng.bytes(5)
        + b"z" * 4
    )
    comp = lzf_compress(raw)
    assert lzf_decompress(comp, len(raw)) == raw
    assert len(comp) < len(raw)
    with pytest.raises(ValueError):
        lzf_decompress(bytes([0x20, 0x05]), 10)  # reference before the start


def test_real_livox_mid40_pcd(realdata):
    path = realdata / "livox-mid40" / "mid40_static_scene2.pcd"
    head = path.read_bytes()[:400].decode("ascii", "replace")
    assert "WIDTH 0" in head and "HEIGHT 0" in head and "POINTS 240887" in head  # the malformed header
    c = read_cloud(path)
    assert len(c) == 240887
    assert set(c.fields) == {"intensity"}
    assert np.all(c.fields["intensity"] == 0)
    x = c.xyz
    assert np.isfinite(x).all() and (x[:, 0] > 0).all()
    off_axis = np.degrees(np.arctan2(np.hypot(x[:, 1], x[:, 2]), x[:, 0]))
    assert 19.0 < off_axis.max() < 19.9  # the 38.4° circular field of view
    # independent decode of the first and last point straight from the bytes
    raw = path.read_bytes()
    off = raw.index(b"DATA binary\n") + len(b"DATA binary\n")
    first = struct.unpack_from("<ffff", raw, off)
    last = struct.unpack_from("<ffff", raw, off + 16 * (240887 - 1))
    np.testing.assert_array_equal(c.xyz[0], first[:3])
    np.testing.assert_array_equal(c.xyz[-1], last[:3])
    parts = list(iter_cloud_chunks(path, 100_000))  # memory-mapped
    assert [len(q) for q in parts] == [100_000, 100_000, 40_887]
    np.testing.assert_array_equal(np.concatenate([q.xyz for q in parts]), c.xyz)


def test_real_registration_pcds(realdata):
    for name, n in (("251370668.pcd", 69088), ("251371071.pcd", 69792)):
        c = read_cloud(realdata / "registration" / name)
        assert len(c) == n and "intensity" in c.fields


def test_real_laz_classes(realdata):
    c = read_cloud(realdata / "dem" / "Topography_2016.laz")
    assert len(c) == 52146
    assert set(np.unique(c.fields["classification"]).tolist()) == {1, 2}
    chunks = list(iter_cloud_chunks(realdata / "dem" / "Topography_2016.laz", 20000))
    assert [len(k) for k in chunks] == [20000, 20000, 12146]
    np.testing.assert_array_equal(np.concatenate([k.xyz for k in chunks]), c.xyz)


def test_open3d_reads_our_pcd_and_ply(tmp_path, sample):
    o3d = pytest.importorskip(
        "open3d", reason="open3d not importable (libusb missing?)", exc_type=ImportError
    )
    xyz, fields = sample
    for name, kw in (("a.pcd", {"pcd_data": "binary_compressed"}), ("b.ply", {})):
        write_cloud(tmp_path / name, xyz, fields, **kw)
        pc = o3d.io.read_point_cloud(str(tmp_path / name))
        tol = float(np.abs(xyz).max()) * 2.0**-24 if name.endswith(".pcd") else 1e-9
        np.testing.assert_allclose(np.asarray(pc.points), xyz, rtol=0, atol=tol)
    o3d.io.write_point_cloud(str(tmp_path / "o3d.pcd"), pc, compressed=True)
    c = read_cloud(tmp_path / "o3d.pcd")
    np.testing.assert_allclose(c.xyz, xyz, rtol=0, atol=float(np.abs(xyz).max()) * 2.0**-24)


def test_las_extra_dims_visible_to_laspy_and_scale_coarsened(tmp_path):
    import laspy

    xyz = np.array([[0.0, 0.0, 0.0], [5e5, 1.0, 2.0], [1.0, 2.0, 3.0]])  # 500 km extent
    write_cloud(tmp_path / "big.las", xyz, {"distance": np.array([1.0, 2.0, 3.0])}, crs="EPSG:2180")
    las = laspy.read(tmp_path / "big.las")
    assert "distance" in las.point_format.extra_dimension_names
    assert las.header.parse_crs().to_epsg() == 2180
    assert las.header.scales[0] >= 1e-3  # 0.1 mm would overflow int32 over 500 km
    np.testing.assert_allclose(np.column_stack([las.x, las.y, las.z]), xyz, atol=las.header.scales[0])


@pytest.mark.parametrize("ext", [".las", ".parquet", ".csv", ".xyz", ".pcd", ".ply"])
def test_iter_cloud_chunks_streams(tmp_path, sample, ext):
    xyz, fields = sample
    path = tmp_path / f"c{ext}"
    write_cloud(path, xyz, fields)
    chunks = list(iter_cloud_chunks(path, 1200))
    assert [len(c) for c in chunks] == [1200] * 4 + [200]
    whole = read_cloud(path)
    np.testing.assert_array_equal(np.concatenate([c.xyz for c in chunks]), whole.xyz)
    np.testing.assert_array_equal(np.concatenate([c.fields["t"] for c in chunks]), whole.fields["t"])


def test_text_headerless_and_cloudcompare_header(tmp_path):
    p = tmp_path / "plain.xyz"
    p.write_text("1 2 3 10\n4 5 6 20\n\n7 8 9 30\n")
    c = read_cloud(p)
    np.testing.assert_array_equal(c.xyz, [[1, 2, 3], [4, 5, 6], [7, 8, 9]])
    np.testing.assert_array_equal(c.fields["intensity"], [10, 20, 30])
    q = tmp_path / "cc.txt"
    q.write_text("//X Y Z Scalar_field\n1.5 2 3 0.25\n")
    c = read_cloud(q)
    np.testing.assert_array_equal(c.xyz, [[1.5, 2, 3]])
    assert c.fields["Scalar_field"].tolist() == [0.25]


def test_nonfinite_points(tmp_path):
    xyz = np.array([[1.0, 2, 3], [np.nan, 0, 0], [4, 5, 6], [0, np.inf, 0]])
    write_cloud(tmp_path / "n.pcd", xyz, {"i": np.arange(4.0)})
    with pytest.warns(PartialInputWarning, match="dropped 2 of 4"):
        c = read_cloud(tmp_path / "n.pcd")
    np.testing.assert_array_equal(c.fields["i"], [0, 2])
    with pytest.raises(InputError, match="point 1 has non-finite"):
        read_cloud(tmp_path / "n.pcd", nonfinite="error")
    assert len(read_cloud(tmp_path / "n.pcd", nonfinite="keep")) == 4


def test_malformed_clouds(tmp_path, sample):
    xyz, fields = sample
    good = tmp_path / "good.pcd"
    write_cloud(good, xyz[:100], fields={"intensity": fields["intensity"][:100]})
    raw = good.read_bytes()
    cases = {
        "trunc.pcd": (raw[:-7], r"truncated PCD.*offset \d+"),
        "nodata.pcd": (raw[: raw.index(b"DATA")], "no DATA line"),
        "notpcd.pcd": (b"hello world\n" + raw, "not a PCD file"),
        "badtype.pcd": (raw.replace(b"TYPE F", b"TYPE Q", 1), "unsupported TYPE"),
        "empty.ply": (b"", "empty file"),
        "magic.ply": (b"plx\nformat ascii 1.0\nend_header\n", "not a PLY"),
        "trunc.ply": (b"ply\nformat binary_little_endian 1.0\nelement vertex 10\nproperty float x\n"
                      b"property float y\nproperty float z\nend_header\n" + b"\0" * 50, "truncated PLY"),
        "junk.csv": (b"x,y,z\n1,2,3\n4,five,6\n", "line 3"),
        "short.xyz": (b"1 2 3\n4 5\n", "line 2"),
        "garbage.las": (b"LASF" + b"\x01" * 300, "point data offset"),
        "notlas.las": (b"PK\x03\x04" + b"\x00" * 400, "not a LAS/LAZ file"),
        "garbage.e57": (b"ASTM-E57" + b"\x00" * 100, "not a readable E57"),
        "garbage.parquet": (b"PAR1 nonsense", "not a readable Parquet"),
    }  # fmt: skip
    for name, (content, pattern) in cases.items():
        p = tmp_path / name
        p.write_bytes(content)
        with pytest.raises(InputError, match=pattern) as ei:
            read_cloud(p)
        assert name in str(ei.value), f"{name}: message must name the file: {ei.value}"
        assert "\n" not in str(ei.value)
    las = tmp_path / "t.las"
    write_cloud(las, xyz, fields)
    las.write_bytes(las.read_bytes()[:-100])
    with pytest.raises(InputError, match="truncated LAS"):
        read_cloud(las)
    ascii_pcd = tmp_path / "a.pcd"
    write_cloud(ascii_pcd, xyz[:5], pcd_data="ascii")
    lines = ascii_pcd.read_text().splitlines()
    lines[13] = "1.0 2.0 oops"  # header is 11 lines + 2 good rows → line 14
    ascii_pcd.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match="line 14"):
        read_cloud(ascii_pcd)
    with pytest.raises(InputError, match="unknown point-cloud extension"):
        read_cloud(tmp_path / "x.obj")
    with pytest.raises(InputError, match="not found"):
        read_cloud(tmp_path / "missing.ply")


def test_failed_write_leaves_nothing(tmp_path):
    old = tmp_path / "out.ply"
    write_cloud(old, np.zeros((2, 3)))
    before = old.read_bytes()
    with pytest.raises(ValueError):
        write_cloud(old, np.ones((3, 3)), {"label": np.array(["a", "b", "c"])})
    assert old.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.ply"]


def test_cloud_dataclass_checks():
    c = Cloud(np.arange(6.0).reshape(2, 3), {"a": np.array([1, 2])})
    assert len(c.subset(np.array([True, False]))) == 1
    with pytest.raises(ValueError):
        Cloud(np.zeros((2, 3)), {"a": np.array([1])})


def test_ply_ascii_big_endian_and_cloudcompare_names(tmp_path):
    ascii_ply = tmp_path / "a.ply"
    ascii_ply.write_text(
        "ply\nformat ascii 1.0\ncomment made by hand\nelement vertex 3\nproperty float x\nproperty float y\n"
        "property float z\nproperty uchar red\nproperty float scalar_Intensity\nelement face 1\n"
        "property list uchar int vertex_indices\nend_header\n"
        "1 2 3 255 0.5\n4 5 6 0 1.5\n\n7 8 9 10 2.5\n3 0 1 2\n"
    )
    c = read_cloud(ascii_ply)
    np.testing.assert_array_equal(c.xyz, [[1, 2, 3], [4, 5, 6], [7, 8, 9]])
    assert c.fields["red"].dtype == np.uint8 and c.fields["red"].tolist() == [255, 0, 10]
    assert c.fields["Intensity"].tolist() == [0.5, 1.5, 2.5]  # CloudCompare's scalar_ prefix removed
    be = tmp_path / "be.ply"
    body = b"".join(struct.pack(">dddi", *r) for r in [(1.5, -2.0, 3.25, -7), (0.0, 1e6, -1e-6, 2**30)])
    be.write_bytes(
        b"ply\nformat binary_big_endian 1.0\nelement vertex 2\nproperty double x\nproperty double y\n"
        b"property double z\nproperty int label\nend_header\n" + body
    )
    c = read_cloud(be)
    np.testing.assert_array_equal(c.xyz, [[1.5, -2.0, 3.25], [0.0, 1e6, -1e-6]])
    assert c.fields["label"].tolist() == [-7, 2**30]
    bad = tmp_path / "bad.ply"
    bad.write_text(ascii_ply.read_text().replace("4 5 6 0 1.5", "4 5 six 0 1.5"))
    with pytest.raises(InputError, match="bad.ply: line 14"):
        read_cloud(bad)


def test_las_written_by_laspy_point_format_3(tmp_path):
    import laspy

    hdr = laspy.LasHeader(point_format=3, version="1.2")
    hdr.scales = [0.001] * 3
    hdr.offsets = [500000.0, 5700000.0, 0.0]
    las = laspy.LasData(hdr)
    las.x = np.array([500001.001, 500002.5])
    las.y = np.array([5700003.25, 5700004.0])
    las.z = np.array([101.5, 99.999])
    las.intensity = np.array([10, 65535], dtype=np.uint16)
    las.gps_time = np.array([12.5, 13.75])
    las.red, las.green, las.blue = (np.array([1, 2], dtype=np.uint16),) * 3
    las.classification = np.array([2, 5], dtype=np.uint8)
    las.write(tmp_path / "pf3.las")
    c = read_cloud(tmp_path / "pf3.las")
    np.testing.assert_allclose(
        c.xyz, [[500001.001, 5700003.25, 101.5], [500002.5, 5700004.0, 99.999]], atol=1e-9
    )
    assert c.fields["intensity"].tolist() == [10, 65535] and c.fields["t"].tolist() == [12.5, 13.75]
    assert c.fields["classification"].tolist() == [2, 5] and c.fields["red"].tolist() == [1, 2]
    assert c.crs is None


def test_e57_two_scans_with_poses_written_by_pye57(tmp_path):
    import pye57

    p = tmp_path / "two.e57"
    e = pye57.E57(str(p), mode="w")
    a = np.array([[1.0, 0, 0], [0, 1.0, 0]])
    for shift in (0.0, 10.0):
        data = {"cartesianX": a[:, 0].copy(), "cartesianY": a[:, 1].copy(), "cartesianZ": a[:, 2].copy(),
                "intensity": np.array([0.25, 0.75])}  # fmt: skip
        # 90° about z, then the shift along x
        e.write_scan_raw(data, rotation=np.array([np.sqrt(0.5), 0, 0, np.sqrt(0.5)]),
                         translation=np.array([shift, 0.0, 0.0]))  # fmt: skip
    e.close()
    c = read_cloud(p)
    np.testing.assert_allclose(c.xyz, [[0, 1, 0], [-1, 0, 0], [10, 1, 0], [9, 0, 0]], atol=1e-6)
    assert c.fields["scan_index"].tolist() == [0, 0, 1, 1]
    np.testing.assert_allclose(c.fields["intensity"], [0.25, 0.75, 0.25, 0.75])


def test_ascii_pcd_short_last_row_and_literal_nan(tmp_path):
    head = "VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA ascii\n"
    cut = tmp_path / "cut.pcd"
    cut.write_text(head + "1 2 3\n4 5")  # truncated inside the last row
    with pytest.raises(InputError, match="cut.pcd: line 11: expected 3 values, found 2"):
        read_cloud(cut)
    nan = tmp_path / "nan.pcd"
    nan.write_text(head + "1 2 3\nnan nan nan\n")  # PCL's invalid point, not a short row
    c = read_cloud(nan, nonfinite="keep")
    assert len(c) == 2 and np.isnan(c.xyz[1]).all()


def test_las_fields_named_like_standard_dimensions(tmp_path):
    import laspy

    xyz = np.array([[0.0, 0, 0], [1, 1, 1], [2, 2, 2]])
    fields = {"intensity": np.array([0.5, 1.25, 70000.0]), "classification": np.array([300, 1, 2]),
              "point_source_id": np.array([1.5, 2.5, 3.5]), "red": np.array([1, 2, 3], dtype=np.uint8)}  # fmt: skip
    write_cloud(tmp_path / "s.las", xyz, fields)
    c = read_cloud(tmp_path / "s.las")
    for k, v in fields.items():
        np.testing.assert_array_equal(c.fields[k], v)  # exact values back under their own names
    las = laspy.read(tmp_path / "s.las")
    assert las.intensity.tolist() == [0, 1, 65535]  # viewers still get a usable standard intensity
    assert las.classification.tolist() == [255, 1, 2]


def _open3d_xyz_intensity(path):
    import open3d as o3d

    t = o3d.t.io.read_point_cloud(str(path))
    return t.point.positions.numpy().astype(np.float64), t.point.intensity.numpy().reshape(-1)


@pytest.mark.parametrize("rel", ["livox-mid40/mid40_static_scene2.pcd", "registration/251370668.pcd",
                                 "imm/data_processed/scan000.pcd"])  # fmt: skip
def test_real_pcds_agree_with_open3d_and_pypcd4(realdata, rel):
    from pypcd4 import PointCloud

    path = realdata / rel
    c = read_cloud(path, nonfinite="keep")
    xyz, inten = _open3d_xyz_intensity(path)
    np.testing.assert_array_equal(c.xyz, xyz)
    np.testing.assert_array_equal(c.fields["intensity"], inten)
    pc = PointCloud.from_path(path)
    assert set(pc.fields) == {"x", "y", "z", *c.fields}
    for k in pc.fields:
        want = pc.pc_data[k]
        got = c.xyz[:, "xyz".index(k)] if k in ("x", "y", "z") else c.fields[k]
        np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("kind", ["ascii", "binary", "binary_compressed"])
def test_written_pcds_read_by_open3d_and_pypcd4(tmp_path, kind):
    from pypcd4 import PointCloud

    rng = np.random.default_rng(7)
    xyz = rng.uniform(-50, 50, (5000, 3)).astype(np.float32).astype(np.float64)
    inten = np.repeat(rng.uniform(0, 255, 50), 100).astype(np.float32)  # runs: LZF back references
    p = tmp_path / f"w_{kind}.pcd"
    write_cloud(p, xyz, {"intensity": inten}, pcd_data=kind)
    o_xyz, o_int = _open3d_xyz_intensity(p)
    np.testing.assert_allclose(o_xyz, xyz, rtol=0, atol=1e-5 if kind == "ascii" else 0)
    np.testing.assert_allclose(o_int, inten, rtol=1e-6)
    pc = PointCloud.from_path(p)
    np.testing.assert_allclose(pc.numpy(("x", "y", "z")), xyz, rtol=0, atol=1e-5 if kind == "ascii" else 0)


@pytest.mark.slow
def test_binary_pcd_and_ply_need_neither_pandas_nor_pyarrow(tmp_path):
    # only ASCII data goes through pandas / pyarrow; the formats' modules import them on first use
    import subprocess
    import sys

    code = (
        "import sys\n"
        "import numpy as np\n"
        "from toolkit.io.clouds import read_cloud, write_cloud\n"
        "xyz = np.arange(30.0).reshape(10, 3)\n"
        f"for name, kw in (('b.pcd', {{'pcd_data': 'binary'}}), ('c.pcd', {{'pcd_data': 'binary_compressed'}}),"
        " ('b.ply', {})):\n"
        f"    p = {str(tmp_path)!r} + '/' + name\n"
        "    write_cloud(p, xyz, {'intensity': xyz[:, 0]}, **kw)\n"
        "    assert np.array_equal(read_cloud(p).xyz, xyz)\n"
        "print(sorted(m for m in ('pandas', 'pyarrow') if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip().splitlines()[-1] == "[]", out.stdout


def test_ascii_pcd_nan_rows_checked_by_line_after_blank_lines(tmp_path):
    # only rows with a NaN are re-read to tell a literal "nan" from a short row; the row → line
    # mapping must skip blank and whitespace-only lines as pandas does
    head = "VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 3\nHEIGHT 1\nPOINTS 3\nDATA ascii\n"
    short = tmp_path / "short.pcd"
    short.write_text(head + "1 2 3\n\n   \nnan nan nan\n4 5\n6 7 8\n")
    with pytest.raises(InputError, match="short.pcd: line 14: expected 3 values, found 2"):
        read_cloud(short, nonfinite="keep")
    good = tmp_path / "good.pcd"
    good.write_text(head + "1 2 3\n\n \t\r\nnan 5 nan\r\n4 5 6\n")
    c = read_cloud(good, nonfinite="keep")
    np.testing.assert_array_equal(c.xyz, [[1, 2, 3], [np.nan, 5, np.nan], [4, 5, 6]])
