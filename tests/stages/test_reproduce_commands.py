"""The CLI and `reproduce` cannot drift apart: every folder `reproduce` writes records the one
`mirrorlidar` command that remakes it, and that command, run into a new folder, gives the
same numbers in every result file (timings and paths aside)."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from cli.main import app
from reports.reproduce import REPO_ROOT, reproduce

SAMPLE = REPO_ROOT / "sample_data"
#: The module runs reproduce once (~2.5 min on 2 busy cores) and every recorded command again.
pytestmark = pytest.mark.slow

#: Every stage record a reproduce run on sample_data/ writes (relative to its output folder).
RECORDS = (
    "sync/points.stage.json",
    "calibration/stage.json",
    "projected/s1.stage.json",
    "projected/s4.stage.json",
    "projected/s5.stage.json",
    "evaluation/planes/stage.json",
    "mapping/livox/stage.json",
    "mapping/vlp16/stage.json",
    "evaluation/c2c_livox_vlp16/stage.json",
    "evaluation/dem/stage.json",
    "evaluation/trajectory_mapping_livox/stage.json",
    "evaluation/trajectory_mapping_vlp16/stage.json",
    "evaluation/trajectory_ekf/stage.json",
    "evaluation/coverage/stage.json",
)
#: Outputs equal only to rounding: the map stage's factor graph (GTSAM) and NDT (Open3D) sum in
#: threads, so two runs differ in the last bits (measured: 7e-15 m in the trajectory, 4e-14 m in
#: the map, 3e-14 relative in the graph errors). Everything else is compared exactly.
ROUNDING = {"mapping/livox/stage.json", "mapping/vlp16/stage.json"}
RTOL = 1e-9
#: Keys whose values are wall times or where things were written, not results.
NOT_RESULTS = ("seconds", "time", "timing", "wall", "started", "path", "points", "capture", "reference", "estimate",
               "compared", "timing_series")


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    if not (SAMPLE / "manifest.json").is_file():
        pytest.skip("sample_data/ has not been generated")
    out = tmp_path_factory.mktemp("reproduce") / "out"
    run_log, _ = reproduce(out, data=SAMPLE, pdf=False)
    bad = [e for e in run_log["stages"] if e["status"] != "ok"]
    assert not bad, bad
    return out


def test_every_folder_records_its_command(run_dir):
    found = sorted(str(p.relative_to(run_dir)) for p in run_dir.rglob("*stage.json") if "data" not in p.parts)
    assert found == sorted(RECORDS)
    for rel in RECORDS:
        rec = json.loads((run_dir / rel).read_text())
        assert rec["command"][0] == "mirrorlidar" and "-o" in rec["command"]
        assert all(e["sha256"] and len(e["sha256"]) == 64 for e in rec["inputs"].values()), rel
        assert rec["versions"]["numpy"] and rec["wall_time_s"] >= 0
        assert rec["outputs"], rel


#: The result type of each stage (stage.json's ``stage``).
RESULTS = {"sync": "SyncStageResult", "calibrate": "CalibrateResult", "project": "ProjectResult",
           "evaluate planes": "PlanesStageResult", "map": "MapResult", "evaluate c2c": "C2CStageResult",
           "evaluate dem": "DEMStageResult", "evaluate trajectory": "TrajectoryStageResult",
           "evaluate coverage": "CoverageStageResult"}


@pytest.mark.parametrize("rel", RECORDS)
def test_results_load_back_with_their_config_and_statistics(run_dir, rel):
    import toolkit

    record = run_dir / rel
    rec = json.loads(record.read_text())
    cls = getattr(toolkit, RESULTS[rec["stage"]])
    res = cls.load(rec["command"][rec["command"].index("-o") + 1])
    assert res.config.model_dump(mode="json") == rec["config"]
    _same_json(res.statistics, rec["statistics"], "statistics")
    assert not res.is_empty()


def _rerun(record: Path, new_out: Path) -> tuple[dict, Path, Path]:
    """Run the recorded command with its output (and anything inside it) moved to `new_out`."""
    rec = json.loads(record.read_text())
    argv = list(rec["command"])
    old = argv[argv.index("-o") + 1]
    new = str(new_out / Path(old).name) if record.name != "stage.json" else str(new_out)
    argv = [new if a == old else (a.replace(old + "/", new + "/", 1) if a.startswith(old + "/") else a)
            for a in argv]
    res = CliRunner().invoke(app, argv[1:])
    assert res.exit_code == 0, (argv, res.output)
    old_dir = Path(old).parent if record.name != "stage.json" else Path(old)
    new_dir = Path(new).parent if record.name != "stage.json" else Path(new)
    return rec, old_dir, new_dir


def _same_json(a, b, where: str, rtol: float = 0.0) -> None:
    if isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), where
        for k in a:
            if not any(w in k for w in NOT_RESULTS):
                _same_json(a[k], b[k], f"{where}.{k}", rtol)
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _same_json(x, y, f"{where}[{i}]", rtol)
    elif isinstance(a, float) and isinstance(b, float) and math.isnan(a):
        assert math.isnan(b), where
    elif isinstance(a, float) and rtol:
        assert b == pytest.approx(a, rel=rtol, abs=rtol), where
    elif isinstance(a, (int, float, bool)) or a is None:
        assert a == b, where


def _same_arrays(a: dict, b: dict, where: str, rtol: float = 0.0) -> None:
    assert set(a) == set(b), where
    for k in a:
        x, y = np.asarray(a[k]), np.asarray(b[k])
        assert x.shape == y.shape, f"{where}:{k}"
        if x.dtype.kind in "fiub":
            np.testing.assert_allclose(x, y, rtol=rtol, atol=rtol, err_msg=f"{where}:{k}")


def _compare(old: Path, new: Path, rtol: float = 0.0) -> None:
    ext = old.suffix.lower()
    if ext in (".png", ".svg", ".pdf"):
        return  # figures: their numbers are in the files beside them
    if ext == ".json":
        _same_json(json.loads(old.read_text()), json.loads(new.read_text()), old.name, rtol)
    elif ext == ".parquet":
        import pyarrow.parquet as pq

        ta, tb = pq.read_table(old), pq.read_table(new)
        _same_arrays({c: ta[c].to_numpy() for c in ta.column_names},
                     {c: tb[c].to_numpy() for c in tb.column_names}, old.name)
    elif ext == ".csv":
        ra, rb = list(csv.reader(old.open())), list(csv.reader(new.open()))
        assert ra == rb, old.name
    elif ext in (".ply", ".las", ".laz", ".pcd"):
        from toolkit.io.clouds import read_cloud

        ca, cb = read_cloud(old), read_cloud(new)
        _same_arrays({"xyz": ca.xyz, **ca.fields}, {"xyz": cb.xyz, **cb.fields}, old.name, rtol)
    elif ext == ".tif":
        from toolkit.io.dem import read_dem

        np.testing.assert_array_equal(read_dem(old).z, read_dem(new).z)
    elif ext == ".txt" and rtol:  # a TUM trajectory
        np.testing.assert_allclose(np.loadtxt(old), np.loadtxt(new), rtol=rtol, atol=rtol)
    else:  # text: TUM trajectories, Markdown/LaTeX/HTML tables
        assert old.read_text() == new.read_text(), old.name


@pytest.mark.parametrize("rel", RECORDS)
def test_recorded_command_remakes_the_same_numbers(run_dir, rel, tmp_path):
    record = run_dir / rel
    rec, old_dir, new_dir = _rerun(record, tmp_path / "again")
    files = list(rec["outputs"])
    rtol = RTOL if rel in ROUNDING else 0.0
    assert files
    for name in files:
        if name.endswith("stage.json"):
            continue
        assert (new_dir / name).is_file(), name
        _compare(old_dir / name, new_dir / name, rtol)
    again = json.loads((new_dir / Path(record.name)).read_text())
    _same_json(rec["statistics"], again["statistics"], "statistics", rtol)
    assert {k: v["sha256"] for k, v in rec["inputs"].items()} == {k: v["sha256"] for k, v in again["inputs"].items()}


def test_evaluate_planes_gives_reproduces_table(run_dir, tmp_path):
    """`mirrorlidar evaluate planes` with reproduce's inputs, written by hand: the same Table 1."""
    cal = run_dir / "calibration" / "calib_physical.json"
    clouds = [a for s in ("s1", "s4", "s5") for a in ("--cloud", str(run_dir / "projected" / f"{s}.parquet"))]
    args = ["evaluate", "planes", "--reference", str(SAMPLE / "calibration" / "gt.pcd"), *clouds,
            "--features", str(SAMPLE / "calibration" / "features.yaml"), "--stations-from", str(cal),
            "--stations", "s1,s4,s5", "-o", str(tmp_path / "planes")]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    ours = (tmp_path / "planes" / "table.csv").read_text()
    assert ours == (run_dir / "evaluation" / "planes" / "table.csv").read_text()
    rows = list(csv.DictReader((tmp_path / "planes" / "table.csv").open()))
    assert [r["feature"] for r in rows] == ["A", "B", "C", "D", "E", "F", "cumulative"]
    distances = [float(r["distance_m"]) for r in rows if r["feature"] != "cumulative"]
    assert all(np.isfinite(distances)), "every feature is seen from its nearest station"
