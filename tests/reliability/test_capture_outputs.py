"""`mirrorlidar sync` outputs move together (issue 18): points, health and timing are renamed as one
unit, an interrupted or failed run leaves the earlier set untouched, stale temporary files of a
killed run are removed by the next one, and Ctrl-C at any moment exits 130 without a traceback."""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from cli.main import app
from tests.helpers.synth import make_capture
from toolkit.io import atomic

REPO = Path(__file__).resolve().parents[2]
TRIO = ("out.parquet", "out.health.json", "out.timing.parquet")


def run(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def captures(tmp_path_factory):
    d = tmp_path_factory.mktemp("caps")
    make_capture(d / "a.pcap", seconds=1.5, seed=51)
    make_capture(d / "b.pcap", seconds=2.5, seed=52)
    return d / "a.pcap", d / "b.pcap"


def trio_state(folder: Path) -> dict:
    """Which capture each of the three files comes from, and whether they agree."""
    h = json.loads((folder / "out.health.json").read_text())
    meta = pq.ParquetFile(folder / "out.parquet").schema_arrow.metadata or {}
    rows = pq.ParquetFile(folder / "out.parquet").metadata.num_rows
    timing_rows = pq.ParquetFile(folder / "out.timing.parquet").metadata.num_rows
    return {"health": Path(h["capture"]).name, "points": Path(meta[b"capture"].decode()).name,
            "rows_match": rows == h["livox"]["points_written"], "timing_rows": timing_rows}


def temporaries(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if ".part" in p.name)


def test_a_full_disk_while_writing_a_sidecar_keeps_the_earlier_set(captures, tmp_path, monkeypatch):
    a, b = captures
    assert run("sync", a, "-o", tmp_path / "out.parquet").exit_code == 0
    before = {n: (tmp_path / n).read_bytes() for n in TRIO}

    def full(*_a, **_k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr("toolkit.sync.run.write_json_atomic", full)
    r = run("sync", b, "-o", tmp_path / "out.parquet")
    assert r.exit_code != 0 and "Traceback" not in r.output
    assert {n: (tmp_path / n).read_bytes() for n in TRIO} == before
    assert temporaries(tmp_path) == []


def test_ctrl_c_during_the_renames_still_moves_all_three(captures, tmp_path, monkeypatch):
    """sync_capture's own commit (also used outside the CLI's stage runner): Ctrl-C right after the
    point table is renamed is held until the sidecars are renamed too."""
    from toolkit.sync import sync_capture

    a, b = captures
    sync_capture(a, tmp_path / "out.parquet")
    real = os.replace
    calls = []

    def replace_then_interrupt(src, dst):
        real(src, dst)
        calls.append(Path(dst).name)
        if Path(dst).name == "out.parquet":
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)

    monkeypatch.setattr(atomic.os, "replace", replace_then_interrupt)
    with pytest.raises(KeyboardInterrupt):
        sync_capture(b, tmp_path / "out.parquet")
    monkeypatch.setattr(atomic.os, "replace", real)
    assert calls[-3:] == list(TRIO)
    st = trio_state(tmp_path)
    assert st["health"] == st["points"] == "b.pcap" and st["rows_match"]
    assert temporaries(tmp_path) == []


def _dead_pid() -> int:
    pid = 4_000_000
    while True:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return pid
        except PermissionError:
            pass
        pid += 1


def test_stale_temporaries_of_a_killed_run_are_removed(captures, tmp_path):
    a, _ = captures
    dead = _dead_pid()
    stale = [f".out.{dead}-k1ll3d00.part.parquet", f".out.health.{dead}-k1ll3d01.part.json",
             ".out.abcd1234.part.parquet", ".out.parquet.stage-x1y2z3"]
    for n in stale[:3]:
        (tmp_path / n).write_bytes(b"\0" * 1000)
    (tmp_path / stale[3]).mkdir()
    (tmp_path / stale[3] / "out.parquet").write_bytes(b"\0" * 1000)
    r = run("sync", a, "-o", tmp_path / "out.parquet")
    assert r.exit_code == 0, r.output
    assert temporaries(tmp_path) == [] and not (tmp_path / stale[3]).exists()
    assert set(TRIO) <= {p.name for p in tmp_path.iterdir()}


def test_remove_stale_parts_keeps_those_of_running_writers(tmp_path):
    dead = _dead_pid()
    stale = [f".out.{dead}-k1ll3d00.part.parquet", f"..out.{dead}-k1ll3d02.part.{dead}-k1ll3d03.part.parquet",
             ".out.abcd1234.part.parquet"]
    alive = [f".out.{os.getppid()}-run2xxxx.part.parquet", ".out.efgh5678.part.parquet", ".outer.1-a.part.x"]
    for n in stale + alive:
        (tmp_path / n).write_bytes(b"\0")
    old = time.time() - 7200
    os.utime(tmp_path / stale[2], (old, old))  # a name without a pid (older scheme), two hours old
    removed = atomic.remove_stale_parts(tmp_path / "out.parquet")
    assert sorted(p.name for p in removed) == sorted(stale)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(alive)


@pytest.mark.slow
def test_sigint_at_any_moment_exits_130_without_a_traceback(captures, tmp_path):
    a, b = captures
    exe = REPO / ".venv" / "bin" / "mirrorlidar"
    if not exe.exists():
        pytest.skip("the console script is not installed (.venv/bin/mirrorlidar)")
    out = tmp_path / "out.parquet"
    assert run("sync", a, "-o", out).exit_code == 0
    outcomes, complete = [], 0
    # from the imports on (an interrupt while Python itself starts, before it has imported its
    # `site` module and so before any of the project's code runs, is the interpreter's own affair)
    for delay in (0.5, 1.2, 2.2, 3.5, 5.0):  # imports, reading, writing, renaming, exit
        p = subprocess.Popen([str(exe), "sync", str(b), "-o", str(out)], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, cwd=tmp_path)
        time.sleep(delay)
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=120)
        outcomes.append(p.returncode)
        assert p.returncode in (0, 130), (delay, p.returncode, err)
        assert "Traceback" not in err, (delay, err)
        assert temporaries(tmp_path) == [] and not [q for q in tmp_path.iterdir() if ".stage-" in q.name], delay
        if (tmp_path / "out.stage.json").exists():  # the record is written last: the set is complete
            st = trio_state(tmp_path)
            assert st["health"] == st["points"] and st["rows_match"], (delay, st)
            complete += 1
    assert 130 in outcomes and complete >= 1


@pytest.mark.slow
def test_sigint_after_the_outputs_are_written_exits_0_or_130(captures, tmp_path):
    """Ctrl-C once the command has printed its last line lands in what used to be the interpreter's
    teardown, where SIGINT is back at the system default: 2 of 8 such runs died by the signal
    itself (returncode -2, nothing on stderr) before main() left without that teardown."""
    a, _ = captures
    exe = REPO / ".venv" / "bin" / "mirrorlidar"
    if not exe.exists():
        pytest.skip("the console script is not installed (.venv/bin/mirrorlidar)")
    codes = []
    for i in range(8):
        p = subprocess.Popen([str(exe), "sync", str(a), "-o", str(tmp_path / f"o{i}.parquet")],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for line in p.stdout:  # "wrote ..." is printed after every output file is in place
            if line.startswith("wrote"):
                break
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=120)
        codes.append(p.returncode)
        assert "Traceback" not in err, err
        assert (tmp_path / f"o{i}.stage.json").is_file()
    assert set(codes) <= {0, 130}, codes
