"""The stage runner's guards (issue 18): an output is never an input, outputs appear whole with
their stage.json, a killed run's leftovers are cleaned, empty results are errors."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest
from click.testing import CliRunner

from cli.main import app
from reports.reproduce import REPO_ROOT
from toolkit.errors import InputError
from toolkit.io.csvlog import write_log
from toolkit.stages._base import StageConfig, StageResult
from toolkit.stages._runner import execute

SAMPLE = REPO_ROOT / "sample_data"


def _cli(*args: str):
    return CliRunner().invoke(app, [str(a) for a in args])


def _one_line_error(res, *words: str) -> None:
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip() and not ln.startswith("Warning:")]
    assert len(lines) == 1 and lines[0].startswith("Error:"), res.output
    for w in words:
        assert w in lines[0], res.output


def _no_leftovers(folder: Path) -> None:
    left = [p.name for p in folder.iterdir() if p.name.startswith(".") or ".part" in p.name]
    assert not left, left


@pytest.fixture()
def calib(tmp_path) -> Path:
    from toolkit.geometry.mirror import nominal_mirror_plane

    p = tmp_path / "calib.json"
    p.write_text(json.dumps({"model": "physical", "mirror_plane": nominal_mirror_plane(0.3).tolist(),
                             "axis": {"py": 0, "pz": 0, "fi": 0, "ka": 0},
                             "stations": {"s1": {"pose_tait_bryan": [1, 2, 0.5, 0, 0, 0.1]}}}))
    return p


@pytest.fixture()
def log(tmp_path) -> Path:
    rng = np.random.default_rng(0)
    n = 500
    b = rng.normal(size=(n, 3)) * [1, 0.2, 0.2] + [1, 0, 0]
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    raw = b * rng.uniform(2, 20, (n, 1))
    raw[::50] = 0.0  # no-return rows
    p = tmp_path / "log.csv"
    write_log(p, {"x": raw[:, 0], "y": raw[:, 1], "z": raw[:, 2], "angle": rng.uniform(0, 2 * np.pi, n),
                  "intensity": np.full(n, 10.0), "t": np.arange(n) * 1e-5})
    return p


@pytest.mark.parametrize("how", ["same", "symlink", "hardlink"])
def test_project_refuses_to_write_over_its_log(tmp_path, log, calib, how):
    before = log.read_bytes()
    out = {"same": log, "symlink": tmp_path / "link.csv", "hardlink": tmp_path / "hard.csv"}[how]
    if how == "symlink":
        out.symlink_to(log)
    elif how == "hardlink":
        os.link(log, out)
    _one_line_error(_cli("project", log, "--calibration", calib, "-o", out), "refusing to write over an input")
    assert log.read_bytes() == before
    _no_leftovers(tmp_path)


@pytest.mark.parametrize("how", ["same", "symlink", "hardlink"])
def test_calibrate_refuses_the_ground_truth_as_output(tmp_path, how):
    src = SAMPLE / "calibration"
    if not (src / "calib.yaml").is_file():
        pytest.skip("sample_data/ has not been generated")
    data = tmp_path / "cal"
    shutil.copytree(src, data, ignore=shutil.ignore_patterns("exact"))
    gt = data / "gt.pcd"
    before = gt.stat().st_size, gt.read_bytes()[:4096]
    out = {"same": gt, "symlink": tmp_path / "calib.json", "hardlink": tmp_path / "hard.json"}[how]
    if how == "symlink":
        out.symlink_to(gt)
    elif how == "hardlink":
        os.link(gt, out)
    _one_line_error(_cli("calibrate", data / "calib.yaml", "-q", "-o", out), "ground_truth")
    assert (gt.stat().st_size, gt.read_bytes()[:4096]) == before
    _no_leftovers(tmp_path)
    _no_leftovers(data)


@pytest.mark.parametrize("how", ["same", "symlink", "hardlink"])
def test_dem_fill_gaps_refuses_the_input_dem(tmp_path, how):
    src = SAMPLE / "dem"
    if not (src / "dem.tif").is_file():
        pytest.skip("sample_data/ has not been generated")
    dem = tmp_path / "dem.tif"
    shutil.copyfile(src / "dem.tif", dem)
    before = dem.read_bytes()
    target = {"same": dem, "symlink": tmp_path / "filled.tif", "hardlink": tmp_path / "hard.tif"}[how]
    if how == "symlink":
        target.symlink_to(dem)
    elif how == "hardlink":
        os.link(dem, target)
    _one_line_error(_cli("evaluate", "dem", src / "rig_cloud.laz", dem, "--fill-gaps", target,
                         "-o", tmp_path / "out"), "input dem")
    assert dem.read_bytes() == before
    assert not (tmp_path / "out").exists()
    _no_leftovers(tmp_path)


@pytest.mark.parametrize("how", ["same", "symlink", "hardlink"])
def test_c2c_export_refuses_the_compared_cloud(tmp_path, how):
    from toolkit.io.clouds import write_cloud

    rng = np.random.default_rng(1)
    a, b = tmp_path / "a.ply", tmp_path / "b.ply"
    write_cloud(a, rng.uniform(0, 1, (300, 3)))
    write_cloud(b, rng.uniform(0, 1, (300, 3)))
    before = a.read_bytes()
    target = {"same": a, "symlink": tmp_path / "e.ply", "hardlink": tmp_path / "h.ply"}[how]
    if how == "symlink":
        target.symlink_to(a)
    elif how == "hardlink":
        os.link(a, target)
    _one_line_error(_cli("evaluate", "c2c", a, b, "--export", target, "-o", tmp_path / "out"), "input compared")
    assert a.read_bytes() == before
    assert not (tmp_path / "out").exists()
    _no_leftovers(tmp_path)


@pytest.mark.slow
def test_c2c_export_outside_the_folder_and_rerun_replaces_the_output(tmp_path):
    from toolkit.io.clouds import read_cloud, write_cloud

    rng = np.random.default_rng(1)
    a, b = tmp_path / "a.ply", tmp_path / "b.ply"
    write_cloud(a, rng.uniform(0, 1, (300, 3)))
    write_cloud(b, rng.uniform(0, 1, (300, 3)) + [0, 0, 0.1])
    out = tmp_path / "out"
    r = _cli("evaluate", "c2c", a, b, "--export", tmp_path / "exp" / "d.ply", "-o", out)
    assert r.exit_code == 0, r.output
    d = read_cloud(tmp_path / "exp" / "d.ply").fields["distance"]
    assert len(d) == 300 and np.all(d > 0)
    rec = json.loads((out / "stage.json").read_text())
    assert rec["extra_outputs"]["export"] == str(tmp_path / "exp" / "d.ply")
    (out / "c2c_histogram.svg").unlink()  # rerun: the earlier output's files are replaced
    (out / "mine.txt").write_text("a user's file stays")
    r = _cli("evaluate", "c2c", a, b, "--method", "local_plane", "-o", out)
    assert r.exit_code == 0, r.output
    assert json.loads((out / "c2c.json").read_text())["method"] == "local_plane"
    assert (out / "c2c_histogram.svg").is_file() and (out / "mine.txt").is_file()
    _no_leftovers(tmp_path)


def test_empty_log_is_an_error_unless_allowed(tmp_path, calib):
    empty = tmp_path / "empty.csv"
    empty.write_text("x,y,z,angle_rad,intensity,timestamp\n")
    _one_line_error(_cli("project", empty, "--calibration", calib, "-o", tmp_path / "e.ply"), "no points",
                    "--allow-empty")
    assert not (tmp_path / "e.parquet").exists() and not (tmp_path / "e.stage.json").exists()
    r = _cli("project", empty, "--calibration", calib, "-o", tmp_path / "e.parquet", "--allow-empty")
    assert r.exit_code == 0, r.output
    rec = json.loads((tmp_path / "e.stage.json").read_text())
    assert rec["statistics"]["count"] == 0 and rec["warnings"] and "--allow-empty" in rec["command"]
    _no_leftovers(tmp_path)


def test_nan_calibration_axis_is_refused(tmp_path, log, calib):
    d = json.loads(calib.read_text())
    d["axis"]["py"] = float("nan")
    calib.write_text(json.dumps(d))
    _one_line_error(_cli("project", log, "--calibration", calib, "-o", tmp_path / "p.ply"), "axis")


def test_project_keeps_no_return_rows_unless_asked(tmp_path, log, calib):
    from toolkit.io.tables import read_table

    assert _cli("project", log, "--calibration", calib, "-o", tmp_path / "all.parquet").exit_code == 0
    assert _cli("project", log, "--calibration", calib, "--drop-no-return", "-o",
                tmp_path / "ret.parquet").exit_code == 0
    assert len(read_table(tmp_path / "all.parquet")["x"]) == 500
    assert len(read_table(tmp_path / "ret.parquet")["x"]) == 490


class _Cfg(StageConfig):
    COMMAND: ClassVar[tuple[str, ...]] = ("test",)
    OUTPUT_KIND: ClassVar = "folder"

    def cli_args(self) -> list[str]:
        return []


class _Res(StageResult):
    def save(self, path) -> list[Path]:
        out = []
        for name in ("a.json", "b.json", "sub/c.json"):
            (path / name).parent.mkdir(parents=True, exist_ok=True)
            (path / name).write_text(json.dumps(self.statistics))
            out.append(path / name)
        return out


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_a_failing_stage_leaves_nothing_and_stale_temporaries_are_removed(tmp_path):
    out = tmp_path / "out"
    dead = _dead_pid()
    stale = tmp_path / f".out.stage-{dead}-killed"
    stale.mkdir()
    (stale / "a.json").write_text("{}")
    part = tmp_path / f".out.{dead}-x1y2.part.parquet"
    part.write_text("half")
    live = tmp_path / ".out.stage-1-running"  # pid 1 is alive: a concurrent writer keeps its folder
    live.mkdir()

    def boom(tmp: Path):
        (tmp / "a.json").write_text("{}")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        execute(_Cfg(output=out), boom)
    assert not out.exists() and not stale.exists() and not part.exists()
    assert live.is_dir()
    live.rmdir()
    res = execute(_Cfg(output=out), lambda tmp: _Res(_Cfg(output=out), {"count": 3}))
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()) == \
        ["a.json", "b.json", "stage.json", "sub/c.json"]
    assert res.record["outputs"] == ["a.json", "b.json", "sub/c.json"]
    assert oct(out.stat().st_mode & 0o777) != oct(0o700)
    _no_leftovers(tmp_path)


def test_ctrl_c_just_after_the_temporary_folder_is_made_leaves_nothing(tmp_path, monkeypatch):
    """CI, 2026-12-17 (a loaded machine): a SIGINT sent as soon as the stage's temporary folder
    appeared landed before the runner's `try`, and the folder stayed behind."""
    import signal
    import tempfile

    from toolkit.stages import _runner

    real = tempfile.mkdtemp

    def mkdtemp_then_ctrl_c(*args, **kwargs):
        made = real(*args, **kwargs)
        os.kill(os.getpid(), signal.SIGINT)  # delivered at the next bytecode, as a late signal is
        return made

    monkeypatch.setattr(_runner.tempfile, "mkdtemp", mkdtemp_then_ctrl_c)
    ran = []
    with pytest.raises(KeyboardInterrupt):
        execute(_Cfg(output=tmp_path / "out"), lambda tmp: ran.append(tmp))
    assert ran == [] and list(tmp_path.iterdir()) == []


def test_empty_statistics_are_refused_by_the_runner(tmp_path):
    with pytest.raises(InputError, match="allow-empty"):
        execute(_Cfg(output=tmp_path / "o"), lambda tmp: _Res(_Cfg(), {"count": 0}))
    with pytest.raises(InputError, match="allow-empty"):
        execute(_Cfg(output=tmp_path / "o"), lambda tmp: _Res(_Cfg(), {"mean": float("nan")}))
    assert not (tmp_path / "o").exists()
    res = execute(_Cfg(output=tmp_path / "o", allow_empty=True), lambda tmp: _Res(_Cfg(), {"count": 0}))
    assert res.warnings and (tmp_path / "o" / "stage.json").is_file()


def test_a_binary_file_as_calibration_is_one_line(tmp_path, log):
    pcd = tmp_path / "gt.pcd"
    pcd.write_bytes(b"# .PCD v0.7\nVERSION 0.7\nDATA binary\n" + bytes(range(128, 256)))
    _one_line_error(_cli("project", log, "--calibration", pcd, "-o", tmp_path / "p.ply"), "not a calibration JSON")


def test_dem_crs_conflict_and_no_overlap_are_errors(tmp_path):
    src = SAMPLE / "dem"
    if not (src / "dem.tif").is_file():
        pytest.skip("sample_data/ has not been generated")
    _one_line_error(_cli("evaluate", "dem", src / "rig_cloud.laz", src / "dem.tif", "--cloud-crs", "EPSG:4326",
                         "-o", tmp_path / "a"), "contradicts")
    from toolkit.io.clouds import read_cloud, write_cloud

    far = read_cloud(src / "rig_cloud.laz").xyz[:1000] + [1e5, 0, 0]  # beside the DEM, not on it
    write_cloud(tmp_path / "far.ply", far)
    _one_line_error(_cli("evaluate", "dem", tmp_path / "far.ply", src / "dem.tif", "--cloud-crs", "EPSG:2180",
                         "-o", tmp_path / "b"), "no point of the cloud")
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
    _no_leftovers(tmp_path)


def test_the_runner_derives_the_inputs_once(tmp_path):
    """input_files() reads the YAML of the map and calibrate stages: once per run, not per guard."""
    calls = []

    class _Counted(_Cfg):
        def input_files(self) -> dict[str, Path]:
            calls.append(1)
            return {}

    cfg = _Counted(output=tmp_path / "o")
    execute(cfg, lambda tmp: _Res(cfg, {"count": 1}))
    assert (tmp_path / "o" / "stage.json").is_file()
    assert len(calls) == 1


@pytest.mark.parametrize("name", ["calib.json", "calib_dir"])
def test_calibrate_result_loads_back_with_its_statistics(tmp_path, calib, name):
    from toolkit.io.calibration_file import load_calibration
    from toolkit.stages.calibrate import CalibrateConfig, CalibrateResult

    c = load_calibration(calib)
    stats = {"model": "physical", "models": {"physical": {"rms_m": 0.004, "n_correspondences": 10, "iterations": 3,
                                                          "converged": True, "validation_rms_m": 0.005}}}
    out = tmp_path / "out" / name
    cfg = CalibrateConfig(calibration_config=tmp_path / "calib.yaml", output=out)
    execute(cfg, lambda tmp: CalibrateResult(cfg, stats, {"physical": c}))
    back = CalibrateResult.load(out)
    assert back.statistics == stats and back.model == "physical"
    assert back.calibration.model_dump() == c.model_dump()
    assert back.config.model_dump() == cfg.model_dump()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="per-thread nice values are Linux's")
def test_the_input_hashes_run_at_idle_priority_and_leave_the_process_alone(tmp_path, monkeypatch):
    """The SHA-256 thread lowers its own priority only (the stage's computation keeps the
    process's), and its digests are the files' SHA-256."""
    import hashlib
    import threading

    from toolkit.stages import _runner

    f = tmp_path / "input.bin"
    f.write_bytes(np.random.default_rng(0).bytes(1 << 20))
    seen, real = {}, _runner._sha256

    def spy(path):
        seen["nice"] = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
        return real(path)

    monkeypatch.setattr(_runner, "_sha256", spy)
    before = os.getpriority(os.PRIO_PROCESS, 0)
    got = _runner._Hasher({"log": f}).result()
    assert got["log"]["sha256"] == hashlib.sha256(f.read_bytes()).hexdigest() and got["log"]["bytes"] == 1 << 20
    assert seen["nice"] == max(before, _runner.HASHER_NICE)
    assert os.getpriority(os.PRIO_PROCESS, 0) == before
