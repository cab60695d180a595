"""Corrupted and edge-case inputs through the public readers and the CLI (issue 10).

Every case either fails with a one-line message naming the file and NO output file (exit 2),
or succeeds on its good part and says what it skipped (a warning, counts in the health JSON).
"""

from __future__ import annotations

import json
import logging
import os
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from cli.main import app
from tests.helpers import rigdata
from toolkit.errors import InputError
from toolkit.io.csvlog import write_log
from toolkit.io.tables import read_table

#: whole CLI commands on damaged inputs: the whole module is left out of `make test-fast`
pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[2]


# ----------------------------------------------------------------------------- helpers


def run(*args: str):
    """Invoke the CLI in-process; returns the click Result."""
    return CliRunner().invoke(app, [str(a) for a in args])


def assert_input_error(result, *needles: str) -> None:
    """Exit code 2 and one line on stderr naming what is wrong."""
    assert result.exit_code == 2, (result.exit_code, result.output, result.exception)
    err = result.stderr.strip()
    assert err.startswith("Error: "), err
    assert "\n" not in err, err
    assert "Traceback" not in result.output
    for n in needles:
        assert n in err, (n, err)


def outputs(folder: Path, stem: str = "out") -> list[str]:
    """Files in `folder` that belong to an output named `stem` (incl. temporaries and sidecars)."""
    return sorted(p.name for p in folder.iterdir() if p.name.startswith((stem, f".{stem}")))


@pytest.fixture(scope="module")
def good_capture(tmp_path_factory) -> Path:
    return rigdata.write_capture(tmp_path_factory.mktemp("cap") / "good.pcap")


@pytest.fixture(scope="module")
def good_sync(good_capture, tmp_path_factory):
    out = tmp_path_factory.mktemp("sync") / "out.parquet"
    r = run("sync", good_capture, "-o", out)
    assert r.exit_code == 0, r.output
    return out, json.loads(out.with_name("out.health.json").read_text())


def _records(data: bytes) -> list[tuple[int, int]]:
    """(offset, total length) of every classic-pcap record, parsed independently."""
    pos, out = 24, []
    while pos + 16 <= len(data):
        incl = struct.unpack_from("<I", data, pos + 8)[0]
        out.append((pos, 16 + incl))
        pos += 16 + incl
    return out


def _counts(o: object, prefix: str = "") -> list[tuple[str, object]]:
    """(dotted key, value) of every leaf of a health JSON (keys only, never the paths it names)."""
    if isinstance(o, dict):
        return [kv for k, v in o.items() for kv in _counts(v, f"{prefix}{k}.")]
    return [(prefix.rstrip("."), o)]


# ----------------------------------------------------------------------------- pcap captures


@pytest.mark.parametrize(
    ("name", "content", "needle"),
    [
        ("empty.pcap", b"", "too short"),
        ("magic.pcap", b"\x00\x01\x02\x03" + b"\x00" * 60, "not a pcap"),
        ("text.pcap", b"x,y,z,angle_rad,intensity,timestamp\n1,2,3,4,5,6\n", "not a pcap"),
    ],
)
def test_sync_rejects_non_captures(tmp_path, name, content, needle):
    cap = tmp_path / name
    cap.write_bytes(content)
    r = run("sync", cap, "-o", tmp_path / "out.parquet")
    assert_input_error(r, name, needle)
    assert outputs(tmp_path) == []


def test_sync_missing_capture(tmp_path):
    r = run("sync", tmp_path / "nope.pcap", "-o", tmp_path / "out.parquet")
    assert_input_error(r, "nope.pcap")
    assert outputs(tmp_path) == []


def test_sync_good_capture_reference(good_sync):
    out, health = good_sync
    t = read_table(out)
    assert len(t["t"]) == health["livox"]["points_written"] == 2399 * 100
    assert health["livox"]["foreign_datagrams"] == 0 and health["encoder"]["malformed"] == 0


def test_sync_truncated_capture_processes_good_part(good_capture, good_sync, tmp_path, caplog):
    data = good_capture.read_bytes()
    recs = _records(data)
    off, length = recs[len(recs) // 2]
    cut = tmp_path / "cut.pcap"
    cut.write_bytes(data[: off + length // 2])  # the cut falls inside a record
    with caplog.at_level(logging.WARNING):
        r = run("sync", cut, "-o", tmp_path / "out.parquet")
    assert r.exit_code == 0, r.output
    assert any("truncated" in m for m in caplog.messages), caplog.messages  # says what it skipped
    n = len(read_table(tmp_path / "out.parquet", columns=["t"])["t"])
    assert 0 < n < good_sync[1]["livox"]["points_written"]


def test_sync_truncated_capture_counted_in_health(good_capture, tmp_path):
    data = good_capture.read_bytes()
    off, length = _records(data)[-1]
    cut = tmp_path / "cut.pcap"
    cut.write_bytes(data[: off + length // 2])
    assert run("sync", cut, "-o", tmp_path / "out.parquet").exit_code == 0
    h = json.loads((tmp_path / "out.health.json").read_text())
    assert any(v for k, v in _counts(h) if "truncat" in k), h


def test_sync_corrupt_record_length(good_capture, tmp_path):
    data = bytearray(good_capture.read_bytes())
    off, _ = _records(bytes(data))[500]
    struct.pack_into("<I", data, off + 8, 10_000_000)  # incl_len far beyond any snaplen
    cap = tmp_path / "badlen.pcap"
    cap.write_bytes(bytes(data))
    r = run("sync", cap, "-o", tmp_path / "out.parquet")
    if r.exit_code == 0:  # processing the good part is acceptable only if the skipped part is counted
        h = json.loads((tmp_path / "out.health.json").read_text())
        assert any(v for k, v in _counts(h) if any(w in k for w in ("skipped", "corrupt", "truncat")))
    else:
        assert_input_error(r, "badlen.pcap", "byte offset")
        assert outputs(tmp_path) == []


def test_sync_wrong_packet_lengths_and_unknown_types_are_counted(good_sync, tmp_path):
    lv, _ = rigdata.livox_packets()
    payloads = [bytes(p) for p in lv]
    short = list(range(100, 130))  # 30 packets cut to 1000 bytes
    unknown = list(range(700, 720))  # 20 packets with data_type 9
    for i in short:
        payloads[i] = payloads[i][:1000]
    for i in unknown:
        b = bytearray(payloads[i])
        b[9] = 9
        payloads[i] = bytes(b)
    cap = rigdata.write_capture(tmp_path / "mixed.pcap", livox=payloads)
    r = run("sync", cap, "-o", tmp_path / "out.parquet")
    assert r.exit_code == 0, r.output
    h = json.loads((tmp_path / "out.health.json").read_text())
    assert h["livox"]["foreign_datagrams"] == len(short) + len(unknown)
    assert h["livox"]["points_written"] == (2399 - len(short) - len(unknown)) * 100
    assert len(read_table(tmp_path / "out.parquet", columns=["t"])["t"]) == h["livox"]["points_written"]


def test_sync_all_unknown_data_types_is_an_error(tmp_path):
    lv, _ = rigdata.livox_packets()
    bad = lv.copy()
    bad[:, 9] = 9
    cap = rigdata.write_capture(tmp_path / "unknown.pcap", livox=bad)
    r = run("sync", cap, "-o", tmp_path / "out.parquet")
    assert_input_error(r, "unknown.pcap")
    assert outputs(tmp_path) == []


def test_sync_bad_encoder_magic_counted(tmp_path):
    enc, t_enc = rigdata.encoder_packets()
    lv, t_lv = rigdata.livox_packets()
    enc = enc.copy()
    enc[50:60, :4] = np.frombuffer(b"XXXX", np.uint8)
    from toolkit.io.pcap import write_pcap_arrays

    payloads = [bytes(p) for p in lv] + [bytes(e) for e in enc]
    host = np.concatenate([t_lv + 3e-4, t_enc + 2e-4]) + rigdata.HOST_OFFSET
    src = np.r_[np.full(len(lv), 65000), np.full(len(enc), 10000)]
    dst = np.r_[np.full(len(lv), 56001), np.full(len(enc), 10001)]
    cap = tmp_path / "encmagic.pcap"
    write_pcap_arrays(cap, host, src, dst, payloads)
    r = run("sync", cap, "-o", tmp_path / "out.parquet")
    assert r.exit_code == 0, r.output
    h = json.loads((tmp_path / "out.health.json").read_text())
    assert h["encoder"]["malformed"] == 10


def test_sync_wrong_ports(good_capture, tmp_path):
    r = run(
        "sync", good_capture, "-o", tmp_path / "out.parquet", "--livox-port", "1234", "--encoder-port", "4321"
    )
    assert_input_error(r, "good.pcap", "port")
    assert outputs(tmp_path) == []


def test_sync_failure_keeps_earlier_output(good_capture, tmp_path):
    out = tmp_path / "out.parquet"
    assert run("sync", good_capture, "-o", out).exit_code == 0
    before = {p: (tmp_path / p).read_bytes() for p in outputs(tmp_path)}
    bad = tmp_path / "bad.pcap"
    bad.write_bytes(b"garbage" * 10)
    assert_input_error(run("sync", bad, "-o", out), "bad.pcap")
    assert {p: (tmp_path / p).read_bytes() for p in outputs(tmp_path)} == before


# ----------------------------------------------------------------------------- LVX


def test_lvx_truncated_and_corrupt(tmp_path):
    from toolkit.io.lvx import iter_lvx

    lvx, enc = rigdata.write_lvx_and_encoder(tmp_path)
    data = lvx.read_bytes()
    full = sum(len(b) for b in iter_lvx(lvx))
    assert full == 2399
    cut = tmp_path / "cut.lvx"
    cut.write_bytes(data[: len(data) * 2 // 3 + 5])
    part = sum(len(b) for b in iter_lvx(cut))
    assert 0 < part < full
    sig = tmp_path / "sig.lvx"
    sig.write_bytes(b"livox_tesT" + data[10:])
    with pytest.raises(InputError, match="sig.lvx.*not an LVX"):
        list(iter_lvx(sig))
    r = run("sync", sig, "--encoder", enc, "-o", tmp_path / "out.parquet")
    assert_input_error(r, "sig.lvx")
    assert outputs(tmp_path) == []
    r = run("sync", cut, "--encoder", enc, "-o", tmp_path / "out.parquet")
    assert r.exit_code == 0, r.output
    h = json.loads((tmp_path / "out.health.json").read_text())
    assert h["livox"]["points_written"] == part * 100


# ----------------------------------------------------------------------------- CSV log → project


@pytest.fixture()
def calib_json(tmp_path) -> Path:
    from toolkit.geometry.mirror import nominal_mirror_plane

    p = tmp_path / "calib.json"
    p.write_text(json.dumps({"model": "physical", "mirror_plane": nominal_mirror_plane(0.3).tolist(),
                             "axis": {"py": 0.0, "pz": 0.0, "fi": 0.0, "ka": 0.0},
                             "stations": {"s1": {"pose_tait_bryan": [1, 2, 3, 0, 0, 0.5]}}}))  # fmt: skip
    return p


def _log(path: Path, n: int = 50) -> Path:
    rng = np.random.default_rng(3)
    write_log(path, {"x": rng.uniform(1, 9, n), "y": rng.normal(size=n), "z": rng.normal(size=n),
                     "angle": rng.uniform(0, 6.28, n), "intensity": np.full(n, 9.0), "t": np.arange(n) * 1e-5})  # fmt: skip
    return path


@pytest.mark.parametrize(
    ("junk", "needle"),
    [("1,2,3", "line 7: expected 6 fields, found 3"), ("1,2,three,4,5,6", "line 7: field 3 is not a number"),
     ("1,2,3,nan,5,6", "line 7: non-finite value"), ("1,inf,3,4,5,6", "line 7: non-finite value"),
     ("", "line 7: empty line")],
)  # fmt: skip
@pytest.mark.parametrize("ext", [".parquet", ".ply", ".las"])
def test_project_junk_rows(tmp_path, calib_json, junk, needle, ext):
    log = _log(tmp_path / "station.csv")
    lines = log.read_text().split("\n")
    lines.insert(6, junk)  # becomes line 7
    log.write_text("\n".join(lines))
    r = run("project", log, "--calibration", calib_json, "-o", tmp_path / f"out{ext}")
    assert_input_error(r, "station.csv", needle)
    assert outputs(tmp_path) == []


@pytest.mark.parametrize(
    ("content", "needle"),
    [("", "empty CSV log"), ("a,b,c\n1,2,3\n", "lacks column"), ("x,y,z,angle_rad,intensity,timestamp\n", "no points")],
)  # fmt: skip
def test_project_empty_and_headerless_logs(tmp_path, calib_json, content, needle):
    log = tmp_path / "station.csv"
    log.write_text(content)
    r = run("project", log, "--calibration", calib_json, "-o", tmp_path / "out.ply")
    assert_input_error(r, "station.csv", needle)
    assert outputs(tmp_path) == []


@pytest.mark.parametrize(
    ("calib", "needle"),
    [({"mirror_plane": [0, 0, 1, 0.1], "axis": {}}, "model"),
     ({"model": "physical", "axis": {}}, "mirror_plane"),
     ({"model": "physical", "mirror_plane": [0, 0, 1, 0.1]}, "axis"),
     ({"model": "physical", "mirror_plane": [0, 0, 0, 0.1], "axis": {}}, "zero"),
     ({"model": "physical", "mirror_plane": [0, 0, 1], "axis": {}}, "mirror_plane"),
     ({"model": "physical", "mirror_plane": [0, 0, 1, 0.1], "axis": {"py": "left"}}, "axis.py"),
     ({"model": "optical", "mirror_plane": [0, 0, 1, 0.1], "axis": {}}, "model"),
     ({"model": "physical", "mirror_plane": [0, "nan", 1, 0.1], "axis": {}}, "mirror_plane"),
     ("{not json", "not valid JSON"), ("[1, 2]", "JSON object")],
)  # fmt: skip
def test_project_bad_calibration(tmp_path, calib, needle):
    log = _log(tmp_path / "station.csv")
    cal = tmp_path / "calib.json"
    cal.write_text(calib if isinstance(calib, str) else json.dumps(calib))
    r = run("project", log, "--calibration", cal, "-o", tmp_path / "out.parquet")
    assert_input_error(r, "calib.json", needle)
    assert outputs(tmp_path) == []


def test_project_unknown_station_and_bad_pose(tmp_path, calib_json):
    log = _log(tmp_path / "station.csv")
    assert_input_error(run("project", log, "--calibration", calib_json, "--station", "s9", "-o", tmp_path / "out.ply"),
                       "s9")  # fmt: skip
    r = run("project", log, "--calibration", calib_json, "--pose", "1,2,x", "-o", tmp_path / "out.ply")
    assert r.exit_code == 2
    assert outputs(tmp_path) == []


def test_project_failure_keeps_earlier_output(tmp_path, calib_json):
    log = _log(tmp_path / "station.csv")
    out = tmp_path / "out.ply"
    assert run("project", log, "--calibration", calib_json, "-o", out).exit_code == 0
    before = out.read_bytes()
    bad = tmp_path / "bad.csv"
    bad.write_text(log.read_text() + "1,2\n")
    assert_input_error(run("project", bad, "--calibration", calib_json, "-o", out), "bad.csv", "line 52")
    assert out.read_bytes() == before and outputs(tmp_path) == ["out.ply", "out.stage.json"]  # + its record


# ----------------------------------------------------------------------------- calibration YAML


def _yaml_case(tmp_path: Path, text: str) -> Path:
    from toolkit.io.clouds import write_cloud

    write_cloud(tmp_path / "gt.pcd", np.random.default_rng(0).normal(size=(100, 3)))
    _log(tmp_path / "s1.csv")
    p = tmp_path / "calib.yaml"
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    ("text", "needle"),
    [("model: physical\nstations:\n  - {name: s1, log: s1.csv, pose_tait_bryan: [0,0,0,0,0,0]}\n", "ground_truth"),
     ("ground_truth: gt.pcd\nstations:\n  - {name: s1, log: s1.csv, pose_tait_bryan: [0,0,0]}\n", "pose_tait_bryan"),
     ("ground_truth: gt.pcd\nstations:\n  - {name: s1, log: s1.csv, pose_tait_bryan: [a,0,0,0,0,0]}\n", "pose_tait_bryan"),
     ("ground_truth: gt.pcd\nstations:\n  - {name: s1, pose_tait_bryan: [0,0,0,0,0,0]}\n", "log"),
     ("ground_truth: gt.pcd\nstations:\n  - {name: s1, log: s1.csv, pose_tait_bryan: [0,0,0,0,0,0]}\n"
      "solver: {iterations: many}\n", "solver.iterations"),
     ("ground_truth: gt.pcd\nstations:\n  - {name: s1, log: missing.csv, pose_tait_bryan: [0,0,0,0,0,0]}\n", "missing.csv"),
     ("ground_truth: [unclosed\n", "YAML"),
     ("- just\n- a list\n", "mapping")],
)  # fmt: skip
def test_calibrate_bad_yaml(tmp_path, text, needle):
    cfg = _yaml_case(tmp_path, text)
    r = run("calibrate", cfg, "-o", tmp_path / "out.json")
    assert_input_error(r, "calib.yaml", needle)
    assert outputs(tmp_path) == []


# ----------------------------------------------------------------------------- clouds


def test_cloud_nonfinite_points_dropped_with_count(tmp_path):
    from toolkit.errors import PartialInputWarning
    from toolkit.io.clouds import read_cloud, write_cloud

    xyz = np.random.default_rng(1).normal(size=(20, 3))
    xyz[[3, 11], 1] = np.nan
    xyz[5, 2] = -np.inf
    write_cloud(tmp_path / "c.ply", xyz)
    with pytest.warns(PartialInputWarning, match="dropped 3 of 20 points"):
        assert len(read_cloud(tmp_path / "c.ply")) == 17


# ----------------------------------------------------------------------------- exit codes


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-m", "cli.main", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, env=env, timeout=120)  # fmt: skip


def test_exit_codes_and_debug_traceback_in_a_real_process(tmp_path, calib_json):
    log = _log(tmp_path / "station.csv")
    bad = tmp_path / "bad.csv"
    bad.write_text(log.read_text() + "junk\n")
    p = _cli("project", bad, "--calibration", calib_json, "-o", tmp_path / "out.ply", cwd=tmp_path)
    assert p.returncode == 2
    assert (
        p.stderr.strip().count("\n") == 0 and "bad.csv: line 52" in p.stderr and "Traceback" not in p.stderr
    )
    p = _cli("--debug", "project", bad, "--calibration", calib_json, "-o", tmp_path / "out.ply", cwd=tmp_path)
    assert p.returncode != 0 and "Traceback" in p.stderr and "InputError" in p.stderr
    p = _cli("project", log, "--calibration", calib_json, "--bogus", "-o", tmp_path / "out.ply", cwd=tmp_path)
    assert p.returncode == 2  # usage error
    assert not (tmp_path / "out.ply").exists()


def test_internal_failure_exits_1_with_one_line(tmp_path, calib_json, monkeypatch):
    import toolkit.io.csvlog as csvlog

    def broken(*a, **k):
        raise RuntimeError("simulated bug")

    monkeypatch.setattr(csvlog, "iter_log_chunks", broken)
    r = run(
        "project", _log(tmp_path / "station.csv"), "--calibration", calib_json, "-o", tmp_path / "out.ply"
    )
    assert r.exit_code == 1
    err = r.stderr.strip()
    assert err.startswith("Internal error: RuntimeError: simulated bug") and "\n" not in err
    assert outputs(tmp_path) == []


def test_sync_output_records_input_hashes(tmp_path, good_capture):
    from toolkit.io.tables import file_sha256, read_table_metadata, stale_inputs

    out = tmp_path / "s.parquet"
    assert run("sync", good_capture, "-o", out).exit_code == 0
    assert file_sha256(good_capture) in json.dumps(read_table_metadata(out))
    assert stale_inputs(out) == []


def test_project_output_records_input_hashes(tmp_path, calib_json):
    from toolkit.io.tables import file_sha256, read_table_metadata

    log = _log(tmp_path / "station.csv")
    assert run("project", log, "--calibration", calib_json, "-o", tmp_path / "p.parquet").exit_code == 0
    md = json.dumps(read_table_metadata(tmp_path / "p.parquet"))
    assert file_sha256(log) in md and file_sha256(calib_json) in md


def test_interrupted_sync_leaves_no_partial_output_and_keeps_the_old_one(tmp_path):
    """SIGINT in the middle of a real `mirrorlidar sync` run: exit 130, old output intact, no temporaries."""
    import signal
    import time

    cap = rigdata.write_capture(tmp_path / "long.pcap", t1=45.2)  # 4 M points: ~0.5 s of work at 10 M/s
    out = tmp_path / "out.parquet"
    out.write_bytes(b"earlier result")
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen([sys.executable, "-m", "cli.main", "sync", str(cap), "-o", str(out)], cwd=tmp_path,
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    deadline = time.monotonic() + 120
    # the temporary output appears with the first row group (1 M points in): interrupt right then
    while not any(p.name.startswith(".out.") for p in tmp_path.iterdir()):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline
        time.sleep(0.005)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    assert out.read_bytes() == b"earlier result"
    assert outputs(tmp_path) == ["out.parquet"]


def test_skipped_points_are_reported_once_on_one_line(tmp_path):
    from toolkit.io.clouds import write_cloud

    xyz = np.random.default_rng(0).normal(size=(400, 3))
    xyz[[3, 70]] = np.nan
    write_cloud(tmp_path / "cmp.ply", xyz)
    write_cloud(tmp_path / "ref.ply", np.nan_to_num(xyz) + 0.01)
    r = run("evaluate", "c2c", tmp_path / "cmp.ply", tmp_path / "ref.ply", "-o", tmp_path / "out")
    assert r.exit_code == 0, r.output
    lines = [ln for ln in r.stderr.splitlines() if "dropped" in ln]
    assert lines == [f"Warning: {tmp_path / 'cmp.ply'}: dropped 2 of 400 points with non-finite coordinates "
                     "(first: point 3)"], r.stderr  # fmt: skip
    assert (tmp_path / "out" / "c2c.json").exists()
