"""Reference CSV log: streamed reading, decimals on writing, line numbers on bad rows."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from toolkit.errors import InputError, PartialInputWarning
from toolkit.io.csvlog import LOG_COLUMNS, LOG_HEADER, iter_log_chunks, read_log, write_log


def _columns(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "x": rng.normal(size=n) * 30,
        "y": rng.normal(size=n) * 30,
        "z": rng.normal(size=n) * 5,
        "angle": rng.random(n) * 2 * np.pi,
        "intensity": rng.integers(0, 256, n).astype(np.float64),
        "t": 1700000000.0 + np.sort(rng.random(n)) * 60,
    }


def test_write_read_round_trip_decimals(tmp_path):
    cols = _columns(20000)
    p = tmp_path / "log.csv"
    assert write_log(p, cols) == 20000
    assert p.read_text().splitlines()[0] == ",".join(LOG_HEADER)
    back = read_log(p)
    assert list(back) == list(LOG_COLUMNS)
    for k in ("x", "y", "z"):
        assert np.abs(back[k] - cols[k]).max() <= 0.5e-6 + 1e-12  # 6 decimals in metres
    assert np.abs(back["angle"] - cols["angle"]).max() <= 0.5e-9 + 1e-15
    assert (
        np.abs(back["t"] - cols["t"]).max() <= 0.5e-9 + 1e-6 * 1e-9 * 1.7e9 * 2
    )  # ns, within float64 at 1.7e9 s
    np.testing.assert_array_equal(back["intensity"], cols["intensity"])


def test_reader_against_file_written_independently(tmp_path):
    rows = [
        ["0.5", "-1.25", "3", "6.283185307", "12", "0.000010"],
        ["1e-3", "2.5E2", "-0", "0", "255", "12.5"],
    ]
    p = tmp_path / "indep.csv"
    with open(p, "w", newline="") as f:
        w = csv.writer(f, lineterminator="\r\n")  # Windows line ends, as other firmware writes
        w.writerow(LOG_HEADER)
        w.writerows(rows)
    back = read_log(p)
    expect = np.array(rows, dtype=float)
    for j, k in enumerate(LOG_COLUMNS):
        np.testing.assert_array_equal(back[k], expect[:, j])


def test_chunks_are_exact_and_streamed(tmp_path):
    cols = _columns(25_001, seed=1)
    p = tmp_path / "log.csv"
    write_log(p, ({k: v[i : i + 7000] for k, v in cols.items()} for i in range(0, 25_001, 7000)))
    chunks = list(iter_log_chunks(p, chunk_rows=10_000))
    assert [len(c["x"]) for c in chunks] == [10_000, 10_000, 5_001]
    whole = read_log(p)
    for k in LOG_COLUMNS:
        np.testing.assert_array_equal(np.concatenate([c[k] for c in chunks]), whole[k])
        assert np.abs(whole[k] - cols[k]).max() < 1e-6


def test_header_order_and_extra_columns(tmp_path):
    p = tmp_path / "reordered.csv"
    p.write_text("timestamp,intensity,angle_rad,z,y,x,ring\n1,2,3,4,5,6,7\n")
    back = read_log(p)
    assert {k: float(v[0]) for k, v in back.items()} == {
        "t": 1, "intensity": 2, "angle": 3, "z": 4, "y": 5, "x": 6, "ring": 7
    }  # fmt: skip


def _big_log_with(tmp_path, bad_line_no: int, bad_text: str, n: int = 200_000):
    """A log whose line `bad_line_no` is replaced (header is line 1); > one 8 MiB parse block."""
    p = tmp_path / "big.csv"
    write_log(p, _columns(n, seed=2))
    lines = p.read_bytes().split(b"\n")
    lines[bad_line_no - 1] = bad_text.encode()
    p.write_bytes(b"\n".join(lines))
    assert p.stat().st_size > 9 * 2**20
    return p


@pytest.mark.parametrize(
    ("bad", "reason"),
    [("1,2,3,4,5", "expected 6 fields, found 5"), ("1,2,x3,4,5,6", "field 3 is not a number"),
     ("1,2,3,4,5,6,7", "expected 6 fields, found 7"), ("", "empty line"), ("1,nan,3,4,5,6", "non-finite")],
)  # fmt: skip
def test_bad_row_in_a_later_block_is_reported_with_its_line(tmp_path, bad, reason):
    line = 187_654
    p = _big_log_with(tmp_path, line, bad)
    with pytest.raises(
        InputError, match=rf"big\.csv: line {line}: .*{reason}|big\.csv: line {line}: {reason}"
    ):
        for _ in iter_log_chunks(p, chunk_rows=50_000):
            pass


def test_skip_mode_keeps_every_good_row(tmp_path):
    p = _big_log_with(tmp_path, 150_000, "garbage")
    lines = p.read_text().splitlines()
    lines[9] = "1,2,3"  # line 10
    p.write_text("\n".join(lines) + "\n")
    with pytest.warns(PartialInputWarning, match="skipped 2 malformed row.*line 10.*line 150000"):
        back = read_log(p, on_bad_rows="skip")
    assert len(back["x"]) == 200_000 - 2
    good = np.array(
        [float(s.split(",")[0]) for i, s in enumerate(lines[1:], start=2) if i not in (10, 150_000)]
    )
    np.testing.assert_array_equal(back["x"], good)


def test_malformed_files(tmp_path):
    cases = {
        "empty.csv": ("", "empty CSV log"),
        "noheader_short.csv": ("1,2,3\n", "no header and 3 fields"),
        "wrongheader.csv": ("a,b,c,d,e,f\n1,2,3,4,5,6\n", "lacks column"),
        "inf.csv": ("x,y,z,angle_rad,intensity,timestamp\n1,2,3,4,5,6\n1,2,3,inf,5,6\n", "line 3: non-finite value 'inf' .* in column angle_rad"),
    }  # fmt: skip
    for name, (text, pattern) in cases.items():
        p = tmp_path / name
        p.write_text(text)
        with pytest.raises(InputError, match=pattern) as ei:
            read_log(p)
        assert name in str(ei.value) and "\n" not in str(ei.value)
    with pytest.raises(InputError, match="cannot read"):
        read_log(tmp_path / "missing.csv")


def test_header_only_and_headerless(tmp_path):
    p = tmp_path / "h.csv"
    p.write_text(",".join(LOG_HEADER) + "\n")
    assert all(len(v) == 0 for v in read_log(p).values())
    q = tmp_path / "nh.csv"
    q.write_text("1,2,3,4,5,6\n")
    assert read_log(q)["t"].tolist() == [6.0]


def test_write_log_is_atomic(tmp_path):
    p = tmp_path / "log.csv"
    write_log(p, _columns(10))
    before = p.read_bytes()

    def chunks():
        yield _columns(5)
        raise RuntimeError("interrupted")

    with pytest.raises(RuntimeError):
        write_log(p, chunks())
    assert p.read_bytes() == before
    assert [q.name for q in tmp_path.iterdir()] == ["log.csv"]
    with pytest.raises(ValueError, match="missing column"):
        write_log(tmp_path / "x.csv", {"x": np.zeros(2)})
    assert not (tmp_path / "x.csv").exists()


_STREAM_PROBE = """
import sys
from toolkit.io.csvlog import iter_log_chunks
def rss_mb():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096 / 2**20
base = peak = rss_mb()
n = 0
for c in iter_log_chunks(sys.argv[1], chunk_rows=200_000):
    n += len(c["x"])
    peak = max(peak, rss_mb())
print(n, peak - base)
"""


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/statm").exists(), reason="needs /proc to measure memory")
def test_streaming_memory_is_bounded(tmp_path):
    """RSS while streaming does not grow with the log: 8x more rows, (almost) no more memory."""
    row = b"12.345678,-2.250000,3.125000,0.500000000,7,1700000000.000125000\n"
    peaks = {}
    for n in (500_000, 4_000_000):
        p = tmp_path / f"log{n}.csv"
        p.write_bytes(",".join(LOG_HEADER).encode() + b"\n" + row * n)
        out = subprocess.run([sys.executable, "-c", _STREAM_PROBE, str(p)], capture_output=True, text=True,
                             check=True, cwd=Path(__file__).resolve().parents[2], timeout=300)  # fmt: skip
        rows, peak = out.stdout.split()
        assert int(rows) == n
        peaks[n] = float(peak)
        p.unlink()
    data_growth_mb = (4_000_000 - 500_000) * 6 * 8 / 2**20  # the float64 columns of the extra rows: 160 MiB
    assert peaks[4_000_000] - peaks[500_000] < 0.25 * data_growth_mb, peaks
