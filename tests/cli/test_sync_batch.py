"""Batch `mirrorlidar sync` (issue 20 item 3): many captures in parallel, one task each, each
output equal to the single-capture run's, one combined health report, failures reported."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from cli.main import app
from tests.helpers import rigdata
from toolkit.stages.sync import BATCH_POINTS, BATCH_REPORT, SyncStageConfig, run_sync_batch
from toolkit.sync.run import sidecar_paths

#: batches of whole captures: the whole module is left out of `make test-fast`
pytestmark = pytest.mark.slow

GOOD = ("c0", "c1", "c2", "c3")


def run(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def captures(tmp_path_factory) -> Path:
    """Four good captures with different Livox points (seeds) and one that is not a pcap."""
    d = tmp_path_factory.mktemp("caps")
    for k, name in enumerate(GOOD):
        rigdata.write_capture(d / f"{name}.pcap", seed=k)
    (d / "bad.pcap").write_bytes(b"\x00\x01\x02\x03" + bytes(60))
    return d


@pytest.fixture(scope="module")
def singles(captures, tmp_path_factory) -> dict[str, Path]:
    """Each good capture synced on its own, the single-capture command as it always was."""
    out = tmp_path_factory.mktemp("single")
    res = {}
    for name in GOOD:
        r = run("sync", captures / f"{name}.pcap", "-o", out / f"{name}.parquet")
        assert r.exit_code == 0, r.output
        res[name] = out / f"{name}.parquet"
    return res


@pytest.fixture(scope="module")
def batch(captures, tmp_path_factory):
    out = tmp_path_factory.mktemp("batch") / "out"
    r = run("sync", f"{captures}/*.pcap", "-o", out)
    return r, out


def _health(points: Path) -> dict:
    h = json.loads(Path(sidecar_paths(points)[0]).read_text(encoding="utf-8"))
    assert h.pop("points") == str(points.absolute())  # the output's own path and sidecar name
    assert h.pop("timing_series") == Path(sidecar_paths(points)[1]).name
    return h


def assert_same_table(a: Path, b: Path) -> int:
    """Same columns, same values (NaN where the other has NaN); returns the row count."""
    ta, tb = pq.read_table(a), pq.read_table(b)
    assert ta.schema.equals(tb.schema) and ta.num_rows == tb.num_rows
    for name in ta.column_names:
        np.testing.assert_array_equal(ta.column(name).to_numpy(), tb.column(name).to_numpy(), err_msg=name)
    return ta.num_rows


def assert_same_output(batch_points: Path, single_points: Path) -> None:
    """Points, the Fig. 7 timing series and the health JSON equal the single run's."""
    assert assert_same_table(batch_points, single_points) > 100_000
    assert assert_same_table(sidecar_paths(batch_points)[1], sidecar_paths(single_points)[1]) > 0
    assert _health(batch_points) == _health(single_points)


def test_glob_batch_reports_each_capture_and_the_failure(batch, captures):
    r, out = batch
    assert r.exit_code == 1, r.output  # one capture failed
    lines = r.output.splitlines()
    bad = [ln for ln in lines if "bad.pcap" in ln]
    assert len(bad) == 1 and "FAILED" in bad[0] and "not a pcap" in bad[0]
    report = json.loads((out / BATCH_REPORT).read_text(encoding="utf-8"))
    recs = {Path(c["capture"]).stem: c for c in report["captures"]}
    assert sorted(recs) == sorted((*GOOD, "bad"))
    assert report["summary"]["ok"] == 4 and report["summary"]["failed"] == 1
    assert recs["bad"]["status"] == "failed" and "not a pcap" in recs["bad"]["reason"]
    assert "\n" not in recs["bad"]["reason"]
    assert not (out / "bad").exists()  # no output (not even an empty folder) for the failed one
    for name in GOOD:
        rec = recs[name]
        assert rec["status"] == "ok" and rec["reason"] is None
        pts = out / name / BATCH_POINTS
        assert rec["output"] == str(pts.absolute())
        assert rec["points"] == pq.read_metadata(pts).num_rows
        row = next(ln for ln in lines if ln.strip().startswith(f"{name}.pcap"))
        assert row.split()[1:] == [str(rec["points"]), str(rec["drops"]), "ok"]
        assert (out / name / "points.stage.json").is_file()
    assert report["summary"]["points"] == sum(recs[n]["points"] for n in GOOD)


def test_batch_outputs_equal_single_runs(batch, singles):
    _, out = batch
    for name in GOOD:
        assert_same_output(out / name / BATCH_POINTS, singles[name])


def test_captures_run_concurrently(captures, singles, tmp_path):
    """Four tasks on four local threads: their recorded run intervals overlap (not wall time)."""
    out = tmp_path / "b"
    cfgs = [SyncStageConfig(capture=captures / f"{n}.pcap", output=out / n / BATCH_POINTS) for n in GOOD]
    res = run_sync_batch(cfgs, out / BATCH_REPORT, workers=4)
    assert not res.failed
    recs = res.records
    assert [Path(r["capture"]).stem for r in recs] == list(GOOD)  # input order
    assert len({r["worker"] for r in recs}) == 4  # one thread each
    latest_start, earliest_end = max(r["start"] for r in recs), min(r["end"] for r in recs)
    assert latest_start < earliest_end  # all four were running at one moment
    for name in GOOD:
        assert_same_output(out / name / BATCH_POINTS, singles[name])


def test_list_file_with_encoders_and_several_paths(tmp_path, captures, singles):
    """A list file (one capture a line, TAB encoder for an LVX) and plain paths given together."""
    lvx, enc = rigdata.write_lvx_and_encoder(tmp_path)
    (tmp_path / "list.txt").write_text(f"# captures\n{lvx.name}\t{enc.name}\n\n{captures / 'c1.pcap'}\n",
                                       encoding="utf-8")
    r1 = run("sync", lvx, "--encoder", enc, "-o", tmp_path / "single_lvx.parquet")
    assert r1.exit_code == 0, r1.output
    out = tmp_path / "out"
    r = run("sync", captures / "c0.pcap", "--from-list", tmp_path / "list.txt", "-o", out)
    assert r.exit_code == 0, r.output
    assert_same_output(out / lvx.stem / BATCH_POINTS, tmp_path / "single_lvx.parquet")
    assert_same_output(out / "c0" / BATCH_POINTS, singles["c0"])
    assert_same_output(out / "c1" / BATCH_POINTS, singles["c1"])
    report = json.loads((out / BATCH_REPORT).read_text(encoding="utf-8"))
    assert [Path(c["capture"]).stem for c in report["captures"]] == ["c0", lvx.stem, "c1"]


@pytest.mark.parametrize("args, needle", [
    (["{d}/sub/c0.pcap", "{d}/more/sub/c0.pcap"], "share the name 'c0'"),  # stems and folders repeat
    (["{d}/*.nothing"], "matches no capture"),
    (["{d}/c0.pcap", "{d}/c1.pcap", "--encoder", "{d}/c1.pcap"], "--from-list"),
])
def test_batch_input_errors_are_one_line(tmp_path, captures, args, needle):
    for sub in (captures / "sub", captures / "more" / "sub"):
        sub.mkdir(parents=True, exist_ok=True)
        (sub / "c0.pcap").write_bytes((captures / "c0.pcap").read_bytes())
    r = run("sync", *[a.format(d=captures) for a in args], "-o", tmp_path / "out")
    assert r.exit_code == 2, r.output
    assert needle in r.stderr and r.stderr.strip().count("\n") == 0
    assert not (tmp_path / "out").exists()


def test_batch_output_must_be_a_folder(tmp_path, captures):
    r = run("sync", captures / "c0.pcap", captures / "c1.pcap", "-o", tmp_path / "o.parquet")
    assert r.exit_code == 2 and "writes a folder" in r.stderr


def test_single_capture_rejects_scheduler(tmp_path, captures):
    r = run("sync", captures / "c0.pcap", "--scheduler", "tcp://127.0.0.1:1", "-o", tmp_path / "o.parquet")
    assert r.exit_code == 2 and "--scheduler" in r.stderr
    assert not (tmp_path / "o.parquet").exists()


def test_batch_on_a_dask_cluster_equals_local(batch, captures, tmp_path):
    """--scheduler: the same captures on a distributed.LocalCluster give the same outputs."""
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None,
                                  silence_logs=40) as cluster:
        out = tmp_path / "out"
        r = run("sync", f"{captures}/*.pcap", "--scheduler", cluster.scheduler_address, "-o", out)
    assert r.exit_code == 1, r.output
    report = json.loads((out / BATCH_REPORT).read_text(encoding="utf-8"))
    assert report["summary"]["scheduler"] == cluster.scheduler_address
    assert report["summary"]["ok"] == 4 and report["summary"]["failed"] == 1
    for name in GOOD:
        assert_same_output(out / name / BATCH_POINTS, batch[1] / name / BATCH_POINTS)


def test_captures_with_the_same_file_name_are_told_apart_by_their_folders(captures, tmp_path):
    """run1/capture.pcap and run2/capture.pcap: the table and the report name each by its output
    folder, not both 'capture.pcap'."""
    for name, src in (("run1", "c0"), ("run2", "c1")):
        (tmp_path / name).mkdir()
        (tmp_path / name / "capture.pcap").write_bytes((captures / f"{src}.pcap").read_bytes())
    out = tmp_path / "out"
    r = run("sync", f"{tmp_path}/run*/capture.pcap", "-o", out)
    assert r.exit_code == 0, r.output
    rows = [ln.split()[0] for ln in r.output.splitlines() if ln.strip().endswith("ok")]
    assert rows == ["run1", "run2"]
    report = json.loads((out / BATCH_REPORT).read_text(encoding="utf-8"))
    assert [c["name"] for c in report["captures"]] == ["run1", "run2"]
    assert all((out / n / BATCH_POINTS).is_file() for n in ("run1", "run2"))
