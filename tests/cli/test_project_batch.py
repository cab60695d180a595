"""Batch `mirrorlidar project` (issue 20 item 3): many logs in parallel, one task each, each
output equal to the single-log run's and to the ray tracer's truth, one combined report,
failures reported while the others finish."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from cli.main import app
from tests.cli.test_project import AXIS, PLANE, _ray_traced_log
from toolkit.io.clouds import read_cloud
from toolkit.io.csvlog import write_log
from toolkit.io.tables import read_table
from toolkit.stages.project import BATCH_REPORT

GOOD = ("st0", "st1", "st2", "st3")


def run(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """Four ray-traced logs (different seeds) with their true points, a calibration, a bad log."""
    d = tmp_path_factory.mktemp("logs")
    truths = {}
    for k, name in enumerate(GOOD):
        log, truth = _ray_traced_log(n=2000 + 100 * k, seed=10 + k)
        write_log(d / f"{name}.csv", log)
        truths[name] = truth
    (d / "broken.csv").write_text("not,a,log\n1,2\n", encoding="utf-8")
    calib = d / "calib.json"
    calib.write_text(json.dumps({"model": "physical", "mirror_plane": PLANE.tolist(), "axis": AXIS}))
    return d, calib, truths


def test_batch_projects_every_log_like_a_single_run(logs, tmp_path):
    d, calib, truths = logs
    single = tmp_path / "st1.parquet"
    assert run("project", d / "st1.csv", "--calibration", calib, "-o", single).exit_code == 0
    out = tmp_path / "out"
    r = run("project", f"{d}/*.csv", "--calibration", calib, "-o", out)
    assert r.exit_code == 1, r.output  # the broken log failed, the others finished
    assert "broken  FAILED:" in r.output and "Traceback" not in r.output
    report = json.loads((out / BATCH_REPORT).read_text(encoding="utf-8"))
    assert report["summary"]["logs"] == 5 and report["summary"]["ok"] == 4 and report["summary"]["failed"] == 1
    recs = {Path(x["log"]).stem: x for x in report["logs"]}
    assert recs["broken"]["status"] == "failed" and recs["broken"]["reason"] and recs["broken"]["output"] is None
    assert not (out / "broken").exists()
    assert report["summary"]["points"] == sum(len(t) for t in truths.values())
    for name, truth in truths.items():
        table = read_table(out / name / "points.parquet")
        got = np.column_stack([table["x"], table["y"], table["z"]])
        assert np.sqrt(np.mean(np.sum((got - truth) ** 2, axis=1))) < 1e-4  # the ray tracer's points, in order
        assert (out / name / "points.stage.json").is_file() and recs[name]["points"] == len(truth)
    a, b = read_table(out / "st1" / "points.parquet"), read_table(single)
    for col in ("x", "y", "z", "t", "intensity"):
        np.testing.assert_array_equal(a[col], b[col])


def test_batch_format_and_list_file(logs, tmp_path):
    d, calib, truths = logs
    (tmp_path / "list.txt").write_text(f"# two logs\n{d / 'st0.csv'}\n\n{d / 'st2.csv'}\n", encoding="utf-8")
    out = tmp_path / "out"
    r = run("project", "--from-list", tmp_path / "list.txt", "--calibration", calib, "--format", ".ply", "-o", out)
    assert r.exit_code == 0, r.output
    for name in ("st0", "st2"):
        cloud = read_cloud(out / name / "points.ply")
        assert np.sqrt(np.mean(np.sum((cloud.xyz - truths[name]) ** 2, axis=1))) < 1e-4


def test_outputs_of_a_batch_sync_are_named_by_their_folders(logs, tmp_path):
    """`synced/*/points.parquet` (what a batch sync writes) share the stem 'points': the outputs
    take the folders' names; stems and folders both repeating is a one-line error."""
    d, calib, _ = logs
    for name in ("a", "b"):
        (tmp_path / "synced" / name).mkdir(parents=True)
        (tmp_path / "synced" / name / "points.csv").write_bytes((d / "st0.csv").read_bytes())
    r = run("project", f"{tmp_path}/synced/*/points.csv", "--calibration", calib, "-o", tmp_path / "out")
    assert r.exit_code == 0, r.output
    assert "  a  " in r.output and "  b  " in r.output  # the table names them by folder too
    assert (tmp_path / "out" / "a" / "points.parquet").is_file() and (tmp_path / "out" / "b" / "points.parquet").is_file()
    (tmp_path / "x" / "a").mkdir(parents=True)
    (tmp_path / "x" / "a" / "points.csv").write_bytes((d / "st0.csv").read_bytes())
    r = run("project", tmp_path / "synced" / "a" / "points.csv", tmp_path / "x" / "a" / "points.csv",
            "--calibration", calib, "-o", tmp_path / "out2")
    assert r.exit_code == 2 and "share the name 'points'" in r.stderr and r.stderr.strip().count("\n") == 0


@pytest.mark.parametrize("extra, needle", [
    (["--station", "s1"], "--station / --pose place one log"),
    (["--format", ".ply"], None),  # fine in a batch; the single-log case is below
])
def test_batch_option_errors(logs, tmp_path, extra, needle):
    d, calib, _ = logs
    r = run("project", d / "st0.csv", d / "st1.csv", "--calibration", calib, *extra, "-o", tmp_path / "o")
    if needle is None:
        assert r.exit_code == 0, r.output
    else:
        assert r.exit_code == 2 and needle in r.stderr and not (tmp_path / "o").exists()


def test_single_log_refuses_batch_options(logs, tmp_path):
    d, calib, _ = logs
    r = run("project", d / "st0.csv", "--calibration", calib, "--format", ".ply", "-o", tmp_path / "o.parquet")
    assert r.exit_code == 2 and "--format is for a batch" in r.stderr
    r = run("project", d / "st0.csv", d / "st1.csv", "--calibration", calib, "-o", tmp_path / "o.ply")
    assert r.exit_code == 2 and "writes a folder" in r.stderr


@pytest.mark.slow
def test_batch_on_a_dask_cluster_equals_local(logs, tmp_path):
    """--scheduler: the same logs on a distributed.LocalCluster (worker processes, so the tasks
    are pickled) give the same points as the local run."""
    distributed = pytest.importorskip("distributed")
    d, calib, _ = logs
    local = tmp_path / "local"
    assert run("project", d / "st0.csv", d / "st3.csv", "--calibration", calib, "-o", local).exit_code == 0
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=40) as cluster:
        out = tmp_path / "out"
        r = run("project", d / "st0.csv", d / "st3.csv", "--calibration", calib, "--scheduler",
                cluster.scheduler_address, "-o", out)
    assert r.exit_code == 0, r.output
    report = json.loads((out / BATCH_REPORT).read_text(encoding="utf-8"))
    assert report["summary"]["scheduler"] == cluster.scheduler_address and report["summary"]["ok"] == 2
    for name in ("st0", "st3"):
        a, b = read_table(out / name / "points.parquet"), read_table(local / name / "points.parquet")
        for col in ("x", "y", "z", "t"):
            np.testing.assert_array_equal(a[col], b[col])
