"""Parquet point tables: schema order, row groups, atomic streaming writes, metadata."""

from __future__ import annotations

import numpy as np
import pyarrow.parquet as pq
import pytest

from toolkit.errors import InputError
from toolkit.io.tables import (
    PointTableWriter,
    file_sha256,
    iter_table_chunks,
    read_table,
    read_table_metadata,
    stale_inputs,
    table_num_rows,
    write_table,
)


def _chunk(i0: int, n: int) -> dict[str, np.ndarray]:
    idx = np.arange(i0, i0 + n)
    return {
        "flags": (idx % 4).astype(np.uint8),
        "x": idx * 0.001,
        "angle": idx * 1e-4,
        "t": idx * 1e-5,
        "y": -idx * 0.002,
        "z": np.sin(idx),
        "intensity": (idx % 256).astype(np.float32),
    }


def test_streaming_writer_row_groups_order_and_metadata(tmp_path):
    p = tmp_path / "points.parquet"
    with PointTableWriter(p, row_group_rows=1000, metadata={"input_sha256": "ab12"}) as w:
        for i0 in range(0, 2500, 700):
            w.write(_chunk(i0, min(700, 2500 - i0)))
    assert w.rows_written == 2500
    pf = pq.ParquetFile(p)
    assert pf.schema_arrow.names == ["t", "x", "y", "z", "intensity", "angle", "flags"]
    assert [pf.metadata.row_group(i).num_rows for i in range(pf.num_row_groups)] == [1000, 1000, 500]
    assert read_table_metadata(p) == {"input_sha256": "ab12"}
    assert table_num_rows(p) == 2500
    back = read_table(p)
    truth = _chunk(0, 2500)
    for k, v in truth.items():
        assert back[k].dtype == v.dtype
        np.testing.assert_array_equal(back[k], v)
    groups = list(iter_table_chunks(p))
    assert [len(g["t"]) for g in groups] == [1000, 1000, 500]
    parts = list(iter_table_chunks(p, columns=["x", "t"], chunk_rows=600))
    assert set(parts[0]) == {"x", "t"}
    np.testing.assert_array_equal(np.concatenate([q["x"] for q in parts]), truth["x"])


def test_failed_write_leaves_earlier_output_intact(tmp_path):
    p = tmp_path / "out.parquet"
    write_table(p, _chunk(0, 10))
    with pytest.raises(RuntimeError), PointTableWriter(p, row_group_rows=5) as w:
        w.write(_chunk(0, 12))  # row groups already flushed to the temporary file
        raise RuntimeError("interrupted")
    assert table_num_rows(p) == 10
    assert [q.name for q in tmp_path.iterdir()] == ["out.parquet"]
    with pytest.raises(ValueError, match="missing"), PointTableWriter(tmp_path / "bad.parquet") as w:
        w.write(_chunk(0, 3))
        w.write({"x": np.zeros(3)})
    assert not (tmp_path / "bad.parquet").exists()


def test_empty_table(tmp_path):
    p = tmp_path / "empty.parquet"
    write_table(p, {k: v[:0] for k, v in _chunk(0, 1).items()})
    back = read_table(p)
    assert set(back) == set(_chunk(0, 1)) and all(len(v) == 0 for v in back.values())


def test_bad_inputs(tmp_path):
    with pytest.raises(InputError, match="not found"):
        read_table(tmp_path / "nope.parquet")
    g = tmp_path / "garbage.parquet"
    g.write_bytes(b"PAR1" + b"\x00" * 64)
    with pytest.raises(InputError, match="garbage.parquet"):
        read_table(g)
    p = tmp_path / "ok.parquet"
    write_table(p, _chunk(0, 4))
    with pytest.raises(InputError, match="no column"):
        read_table(p, columns=["x", "distance"])
    trunc = tmp_path / "trunc.parquet"
    trunc.write_bytes(p.read_bytes()[:-20])
    with pytest.raises(InputError, match="trunc.parquet"):
        list(iter_table_chunks(trunc))


def test_input_fingerprints_detect_stale_results(tmp_path):
    import hashlib

    src = tmp_path / "capture.pcap"
    src.write_bytes(b"\x01\x02" * 1000)
    cal = tmp_path / "calib.json"
    cal.write_text("{}")
    out = tmp_path / "out.parquet"
    with PointTableWriter(out, inputs={"capture": src, "calibration": cal}, metadata={"stage": "sync"}) as w:
        w.write(_chunk(0, 5))
    md = read_table_metadata(out)
    assert md["stage"] == "sync"
    assert md["input.capture"] == f"{hashlib.sha256(src.read_bytes()).hexdigest()} {src}"
    assert file_sha256(cal) == hashlib.sha256(b"{}").hexdigest()
    assert stale_inputs(out) == []
    src.write_bytes(b"\x01\x02" * 999 + b"\x01\x03")  # same size, one byte changed
    cal.unlink()
    assert sorted(stale_inputs(out)) == ["calibration", "capture"]


@pytest.mark.parametrize("codec", ["fast", "lz4", "zstd", "snappy", "none"])
def test_every_codec_round_trips_exactly(tmp_path, codec):
    """Each codec changes only the bytes on disk, never a value (the "fast" mix included)."""
    import pyarrow as pa

    rng = np.random.default_rng(3)
    n = 50_000
    cols = {"t": 17.25 + np.arange(n) * 1e-5, "x": rng.integers(-30000, 30000, n) * 1e-3,
            "y": rng.normal(size=n), "z": rng.normal(size=n),
            "intensity": rng.integers(0, 256, n).astype(np.float32), "angle": rng.uniform(0, 2 * np.pi, n),
            "flags": rng.choice(np.array([0, 1, 16], np.uint16), n)}
    schema = pa.schema([pa.field(k, pa.array(v).type, nullable=False) for k, v in cols.items()])
    with PointTableWriter(tmp_path / "p.parquet", schema=schema, compression=codec) as w:
        w.write({k: v[: n // 2] for k, v in cols.items()})
        w.write({k: v[n // 2:] for k, v in cols.items()})
    back = read_table(tmp_path / "p.parquet")
    for k, v in cols.items():
        assert back[k].dtype == v.dtype and np.array_equal(back[k], v), k
    meta = pq.ParquetFile(tmp_path / "p.parquet").metadata.row_group(0)
    used = {meta.column(i).path_in_schema: meta.column(i).compression for i in range(meta.num_columns)}
    if codec == "fast":  # coordinates plain, time compressed
        assert used["x"] == "UNCOMPRESSED" and used["t"] == "LZ4"
    else:
        assert set(used.values()) == {"UNCOMPRESSED" if codec == "none" else codec.upper()}


def test_unknown_codec_is_refused(tmp_path):
    with pytest.raises(ValueError, match="unknown Parquet codec"), \
            PointTableWriter(tmp_path / "p.parquet", compression="brotli2") as w:
        w.write({"t": np.zeros(3)})
