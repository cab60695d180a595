"""Hypothesis fuzzing of the readers: any byte soup gives data or an InputError, nothing else.

Readers covered: Livox SDK v1 packets, encoder packets, pcap, LVX, the CSV log, PCD (incl.
its LZF codec). Each test also checks a positive property against an independent decode.
"""

from __future__ import annotations

import os
import struct
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from toolkit.constants import COUNTS_PER_REV
from toolkit.errors import InputError
from toolkit.io.clouds import lzf_compress, lzf_decompress, read_cloud, write_cloud
from toolkit.io.csvlog import LOG_COLUMNS, LOG_HEADER, read_log, write_log
from toolkit.io.encoder import MAGIC, decode_encoder_packets, encode_encoder_packets
from toolkit.io.livox import PACKET_LENGTH, decode_livox_packets, encode_livox_packets
from toolkit.io.lvx import iter_lvx, write_lvx
from toolkit.io.pcap import iter_udp_batches, write_pcap_arrays

#: Hypothesis examples through every reader: the whole module is left out of `make test-fast`
pytestmark = pytest.mark.slow

# deterministic in CI; MIRRORLIDAR_FUZZ_EXAMPLES=5000 runs a longer, randomised campaign
_DEEP = int(os.environ.get("MIRRORLIDAR_FUZZ_EXAMPLES", "0"))
FUZZ = settings(max_examples=_DEEP or 120, deadline=None, derandomize=not _DEEP, database=None,
                suppress_health_check=[HealthCheck.too_slow])  # fmt: skip
WORK = Path(tempfile.mkdtemp(prefix="mirrorlidar-fuzz-"))


def _mutate(data: bytes, edits: list[tuple[int, int]]) -> bytes:
    b = bytearray(data)
    for pos, val in edits:
        b[pos % len(b)] = val
    return bytes(b)


edits_st = st.lists(st.tuples(st.integers(0, 2**31), st.integers(0, 255)), min_size=1, max_size=8)


# ---------------------------------------------------------------------------- Livox packets


@FUZZ
@given(st.binary(min_size=0, max_size=3000))
def test_livox_decode_random_bytes(data):
    try:
        pk = decode_livox_packets(data)
    except InputError:
        return
    assert len(data) % PACKET_LENGTH[pk.data_type] == 0


@FUZZ
@given(st.integers(1, 4), st.integers(0, 2**31), edits_st, st.integers(0, 2**32 - 1))
def test_livox_decode_mutated_packets(p, stamp, edits, seed):
    rng = np.random.default_rng(seed)
    pts = rng.integers(-200_000, 200_000, size=(p, 100, 3)) / 1000.0
    refl = rng.integers(0, 256, size=(p, 100))
    mat = encode_livox_packets(np.full(p, stamp), pts, refl, data_type=0, timestamp_type=4)
    # independent decode of the clean packets with struct
    for i in range(p):
        x, y, z, r = struct.unpack_from("<iiiB", mat[i].tobytes(), 18 + 13 * 7)
        np.testing.assert_allclose(decode_livox_packets(mat).points_xyz()[i, 7], np.array([x, y, z]) / 1000.0)
        assert decode_livox_packets(mat).reflectivity()[i, 7] == r
    bad = np.frombuffer(_mutate(mat.tobytes(), edits), np.uint8).reshape(mat.shape)
    try:
        decode_livox_packets(bad)
    except InputError:
        pass


# ---------------------------------------------------------------------------- encoder packets


@FUZZ
@given(st.integers(0, 40), edits_st, st.integers(0, 2**32 - 1))
def test_encoder_decode_counts_bad_magic(n, edits, seed):
    rng = np.random.default_rng(seed)
    seq = rng.integers(0, 2**32, n)
    tus = rng.integers(0, 2**40, n)
    cnt = rng.integers(0, COUNTS_PER_REV, n)
    mat = encode_encoder_packets(seq, tus, cnt).copy()
    if n:
        raw = bytearray(mat.tobytes())
        for pos, val in edits:
            raw[pos % len(raw)] = val
        mat = np.frombuffer(bytes(raw), np.uint8).reshape(n, 24)
    s = decode_encoder_packets(mat)
    rows = [bytes(r) for r in mat]
    good = [r for r in rows if r[:4] == MAGIC]
    assert s.n_malformed == n - len(good)
    assert len(s) == len(good)
    for k, r in enumerate(good):  # independent struct decode
        q, t, c = struct.unpack_from("<IQI", r, 4)
        assert (int(s.seq[k]), int(s.time_us[k]), int(s.count[k])) == (q, t, c)


# ---------------------------------------------------------------------------- pcap


def _small_pcap(n: int, seed: int) -> tuple[bytes, list[int]]:
    rng = np.random.default_rng(seed)
    lengths = rng.integers(1, 300, n)
    payloads = [rng.bytes(int(k)) for k in lengths]
    p = WORK / f"src_{seed}_{n}.pcap"
    write_pcap_arrays(p, np.arange(n) * 1e-3 + 100.0, 65000, 56001, payloads, sort=False)
    return p.read_bytes(), [len(x) for x in payloads]


def _read_all_pcap(path: Path) -> list[int]:
    out: list[int] = []
    for b in iter_udp_batches(path, chunk_bytes=1 << 12):
        out.extend(b.payload_length.tolist())
    return out


@FUZZ
@given(st.integers(1, 30), st.integers(0, 10_000), st.floats(0, 1))
def test_pcap_truncated_anywhere_keeps_complete_records(n, seed, frac):
    data, lengths = _small_pcap(n, seed)
    cut = int(frac * len(data))
    p = WORK / "cut.pcap"
    p.write_bytes(data[:cut])
    if cut < 24:
        with pytest.raises(InputError):
            _read_all_pcap(p)
        return
    got = _read_all_pcap(p)
    ends = 24 + np.cumsum([16 + 42 + k for k in lengths])  # record header + Eth/IP/UDP + payload
    complete = int((ends <= cut).sum())
    assert got == lengths[:complete]


@FUZZ
@given(st.integers(1, 20), st.integers(0, 10_000), edits_st)
def test_pcap_mutated_bytes(n, seed, edits):
    data, _ = _small_pcap(n, seed)
    p = WORK / "mut.pcap"
    p.write_bytes(_mutate(data, edits))
    try:
        _read_all_pcap(p)
    except InputError as exc:
        assert "mut.pcap" in str(exc) and "\n" not in str(exc)


@FUZZ
@given(st.binary(max_size=200))
def test_pcap_random_files(data):
    p = WORK / "rand.pcap"
    p.write_bytes(data)
    try:
        _read_all_pcap(p)
    except InputError:
        pass


# ---------------------------------------------------------------------------- LVX


@pytest.fixture(scope="module")
def lvx_bytes() -> bytes:
    rng = np.random.default_rng(5)
    p = 30
    pts = rng.integers(-50_000, 50_000, size=(p, 100, 3)) / 1000.0
    mat = encode_livox_packets(np.arange(p) * 1_000_000, pts, 7, data_type=0)
    path = WORK / "src.lvx"
    write_lvx(path, mat, np.arange(p) * 0.01)
    return path.read_bytes()


def _read_all_lvx(path: Path) -> int:
    return sum(len(b) for b in iter_lvx(path, chunk_frames=3))


@FUZZ
@given(st.floats(0, 1))
def test_lvx_truncated(lvx_bytes, frac):
    p = WORK / "cut.lvx"
    p.write_bytes(lvx_bytes[: int(frac * len(lvx_bytes))])
    try:
        n = _read_all_lvx(p)
    except InputError:
        return
    assert 0 <= n <= 30


@FUZZ
@given(edits_st)
def test_lvx_mutated(lvx_bytes, edits):
    p = WORK / "mut.lvx"
    p.write_bytes(_mutate(lvx_bytes, edits))
    try:
        _read_all_lvx(p)
    except InputError as exc:
        assert "mut.lvx" in str(exc)


# ---------------------------------------------------------------------------- CSV log

finite = st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False)


@FUZZ
@given(st.lists(st.tuples(*[finite] * 6), min_size=1, max_size=50), st.integers(0, 60),
       st.sampled_from(["1,2,3", "a,b,c,d,e,f", "1,2,3,4,5,6,7", "", "1,2,3,4,5,nan", "1;2;3;4;5;6", "x,y"]))  # fmt: skip
def test_csv_junk_line_is_named(rows, where, junk):
    arr = np.array(rows)
    p = WORK / "fuzz.csv"
    write_log(p, {c: arr[:, j] for j, c in enumerate(LOG_COLUMNS)})
    back = read_log(p)
    for j, c in enumerate(LOG_COLUMNS):
        tol = 0.5e-9 if c in ("angle", "t") else 0.5e-6
        assert np.abs(back[c] - arr[:, j]).max() <= tol * (1 + 1e-9) + 1e-12
    lines = p.read_text().split("\n")  # last element is "" after the final newline
    k = 1 + where % (len(rows) + 1)  # insert before data row k (1-based data index), never before the header
    lines.insert(k, junk)
    p.write_text("\n".join(lines))
    with pytest.raises(InputError, match=rf"fuzz\.csv: line {k + 1}:"):
        read_log(p)


@FUZZ
@given(st.binary(max_size=400))
def test_csv_random_bytes(data):
    p = WORK / "rand.csv"
    p.write_bytes(",".join(LOG_HEADER).encode() + b"\n" + data)
    try:
        cols = read_log(p)
    except InputError as exc:
        assert "rand.csv" in str(exc) and "\n" not in str(exc)
        return
    assert all(np.isfinite(v).all() for v in cols.values())


# ---------------------------------------------------------------------------- PCD and LZF


@FUZZ
@given(st.lists(st.tuples(st.integers(0, 255), st.integers(1, 300)), max_size=40))
def test_lzf_round_trip(runs):
    raw = b"".join(bytes([v]) * k for v, k in runs) + b"tail"
    assert lzf_decompress(lzf_compress(raw), len(raw)) == raw


@FUZZ
@given(st.binary(max_size=300), st.integers(0, 2000))
def test_lzf_decompress_garbage(data, size):
    try:
        out = lzf_decompress(data, size)
    except ValueError:
        return
    assert len(out) == size


@st.composite
def clouds(draw):
    n = draw(st.integers(0, 40))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    xyz = rng.normal(size=(n, 3)) * 100
    kinds = draw(st.lists(st.sampled_from(["f4", "f8", "u1", "i2", "u4", "i8"]), max_size=4))
    fields = {f"f{i}_{k}": (rng.normal(size=n) * 100).astype(k) for i, k in enumerate(kinds)}
    return xyz, fields


@FUZZ
@given(clouds(), st.sampled_from(["ascii", "binary", "binary_compressed"]))
def test_pcd_round_trip_any_fields(cloud, kind):
    xyz, fields = cloud
    p = WORK / "rt.pcd"
    write_cloud(p, xyz, fields, pcd_data=kind, pcd_xyz_dtype="float64")
    c = read_cloud(p)
    np.testing.assert_array_equal(c.xyz, xyz)
    for k, v in fields.items():
        assert c.fields[k].dtype == v.dtype
        np.testing.assert_array_equal(c.fields[k], v)


@pytest.fixture(scope="module")
def pcd_variants() -> dict[str, bytes]:
    rng = np.random.default_rng(11)
    xyz = rng.normal(size=(30, 3))
    out = {}
    for kind in ("ascii", "binary", "binary_compressed"):
        p = WORK / f"v_{kind}.pcd"
        write_cloud(p, xyz, {"intensity": rng.random(30).astype(np.float32)}, pcd_data=kind)
        out[kind] = p.read_bytes()
    return out


@FUZZ
@given(st.sampled_from(["ascii", "binary", "binary_compressed"]), edits_st)
def test_pcd_mutated(pcd_variants, kind, edits):
    p = WORK / "mut.pcd"
    p.write_bytes(_mutate(pcd_variants[kind], edits))
    try:
        read_cloud(p, nonfinite="keep")
    except InputError as exc:
        assert "mut.pcd" in str(exc) and "\n" not in str(exc)


@FUZZ
@given(st.sampled_from(["ascii", "binary", "binary_compressed"]), st.floats(0, 1))
def test_pcd_truncated_is_always_an_error(pcd_variants, kind, frac):
    data = pcd_variants[kind]
    cut = int(frac * len(data))
    assume(cut < len(data))
    if kind == "ascii":  # a cut inside the last number leaves a shorter, valid number: undetectable
        body = data[:cut].split(b"DATA ascii\n", 1)
        assume(len(body) < 2 or len(body[1].split()) < 30 * 4)
    p = WORK / "cut.pcd"
    p.write_bytes(data[:cut])
    with pytest.raises(InputError):
        read_cloud(p)


number_like = st.one_of(
    st.floats(allow_nan=False, allow_infinity=False).map(repr),
    st.integers(-(10**12), 10**12).map(str),
    st.text(alphabet="0123456789+-.eE_x nai", min_size=0, max_size=8),
)


@FUZZ
@given(st.lists(number_like, min_size=6, max_size=6))
def test_csv_row_diagnosis_agrees_with_the_parser(fields):
    """Whatever pyarrow rejects, the error names line 2 and why (never an anonymous block)."""
    p = WORK / "row.csv"
    p.write_text(",".join(LOG_HEADER) + "\n" + ",".join(fields) + "\n")
    try:
        cols = read_log(p)
    except InputError as exc:
        assert "row.csv: line 2: " in str(exc) and "unparseable" not in str(exc), str(exc)
        return
    for j, c in enumerate(LOG_COLUMNS):
        assert cols[c][0] == float(fields[j])


@st.composite
def named_clouds(draw):
    n = draw(st.integers(1, 30))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    xyz = rng.uniform(-1e3, 1e3, size=(n, 3))
    names = draw(st.lists(st.sampled_from(["intensity", "t", "distance", "submap_id", "ring", "classification",
                                           "angle", "gps_time", "red", "nx"]), unique=True, max_size=5))  # fmt: skip
    fields = {}
    for name in names:
        kind = draw(st.sampled_from(["f8", "f4", "u1", "u2", "i4"]))
        fields[name] = (rng.uniform(0, 250, n)).astype(kind)
    return xyz, fields


@FUZZ
@given(named_clouds(), st.sampled_from([".ply", ".las", ".laz", ".parquet", ".csv", ".txt", ".pcd"]))
def test_every_format_round_trips_any_named_fields(cloud, ext):
    xyz, fields = cloud
    p = WORK / f"any{ext}"
    write_cloud(p, xyz, fields, pcd_xyz_dtype="float64")
    c = read_cloud(p)
    np.testing.assert_allclose(c.xyz, xyz, rtol=0, atol=0.5e-4 + 1e-9 if ext in (".las", ".laz") else 0)
    for k, v in fields.items():
        np.testing.assert_array_equal(
            c.fields[k].astype(v.dtype),
            v,
            err_msg=f"{ext} {k}",  # text keeps values, not dtypes
        )
