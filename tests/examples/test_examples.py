"""Every script in examples/ runs on sample_data/ in under a minute, and the numbers it prints
are the CLI's for the same inputs (each test runs the matching commands independently)."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from cli.main import app
from reports.reproduce import REPO_ROOT

EXAMPLES = REPO_ROOT / "examples"
SAMPLE = REPO_ROOT / "sample_data"
CAL = SAMPLE / "calibration"


@pytest.fixture(autouse=True)
def _needs_sample():
    if not (SAMPLE / "manifest.json").is_file():
        pytest.skip("sample_data/ has not been generated")


def run_example(name: str) -> dict[str, float]:
    """Run examples/<name>.py in a fresh interpreter; its ``key = value`` lines as numbers."""
    t0 = time.perf_counter()
    res = subprocess.run([sys.executable, str(EXAMPLES / f"{name}.py")], capture_output=True, text=True,
                         cwd=REPO_ROOT, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    assert time.perf_counter() - t0 < 60, f"{name} took {time.perf_counter() - t0:.0f} s"
    out = {}
    for line in res.stdout.splitlines():
        key, eq, value = line.partition(" = ")
        if eq:
            out[key.strip()] = float(value)
    assert out, res.stdout
    return out


def cli(*args) -> None:
    res = CliRunner().invoke(app, [str(a) for a in args])
    assert res.exit_code == 0, res.output


def close(printed: float, exact: float) -> bool:
    """`printed` is `exact` shown with 6 significant digits."""
    return printed == pytest.approx(exact, rel=6e-6, abs=1e-12) or (np.isnan(printed) and np.isnan(exact))


def test_every_example_is_tested():
    here = Path(__file__).read_text()
    names = sorted(p.stem for p in EXAMPLES.glob("*.py"))
    assert len(names) >= 5
    assert all(f'run_example("{n}")' in here for n in names), names


@pytest.mark.slow
def test_project_log(tmp_path):
    got = run_example("project_log")
    cli("project", CAL / "station1.csv", "--calibration", CAL / "truth.json", "--station", "s1", "--drop-no-return",
        "-o", tmp_path / "s1.parquet")
    from toolkit.io.tables import read_table

    t = read_table(tmp_path / "s1.parquet")
    xyz = np.column_stack([t["x"], t["y"], t["z"]])
    assert got["points"] == len(xyz)
    for i, a in enumerate("xyz"):
        assert got[f"centroid_{a}"] == pytest.approx(xyz[:, i].mean(), abs=1e-6)
        assert got[f"extent_{a}"] == pytest.approx(np.ptp(xyz[:, i]), abs=1e-6)


@pytest.mark.slow
def test_calibrate_and_validate(tmp_path):
    got = run_example("calibrate_and_validate")
    cli("calibrate", CAL / "calib.yaml", "-q", "-o", tmp_path / "calib.json")
    c = json.loads((tmp_path / "calib.json").read_text())
    assert close(got["rms_mm"], c["rms_m"] * 1000)
    for name, s in c["stations"].items():
        assert close(got[f"station_{name}_rms_mm"], s["rms_m"] * 1000)
    assert got["mirror_normal_error_deg"] < 0.5 and abs(got["mirror_d_error_mm"]) < 5  # against the truth


@pytest.mark.slow
def test_planes_and_c2c(tmp_path):
    got = run_example("planes_and_c2c")
    clouds = []
    for i in (1, 4, 5):
        cli("project", CAL / f"station{i}.csv", "--calibration", CAL / "truth.json", "--station", f"s{i}",
            "--drop-no-return", "-o", tmp_path / f"s{i}.parquet")
        clouds += ["--cloud", tmp_path / f"s{i}.parquet"]
    cli("evaluate", "planes", "--reference", CAL / "gt.pcd", *clouds, "--features", CAL / "features.yaml",
        "--stations-from", CAL / "truth.json", "--stations", "s1,s4,s5", "-o", tmp_path / "planes")
    for row in csv.DictReader((tmp_path / "planes" / "table.csv").open()):
        assert got[f"{row['feature']}_n_sys"] == int(row["n_sys"])
        assert close(got[f"{row['feature']}_sigma_sys_mm"], float(row["sigma_sys_m"] or "nan") * 1000)
    cli("evaluate", "c2c", tmp_path / "s1.parquet", CAL / "gt.pcd", "--max-distance-m", "0.5", "-o", tmp_path / "c2c")
    s = json.loads((tmp_path / "c2c" / "c2c.json").read_text())
    assert got["c2c_count"] == s["count"]
    assert close(got["c2c_mean_cm"], s["mean"] * 100) and close(got["c2c_median_cm"], s["median"] * 100)


@pytest.mark.slow
def test_map_and_ape(tmp_path):
    got = run_example("map_and_ape")
    cli("map", SAMPLE / "mapping" / "map.yaml", "-o", tmp_path / "map")
    cli("evaluate", "trajectory", SAMPLE / "mapping" / "truth_tum.txt", tmp_path / "map" / "trajectory_tum.txt",
        "--max-diff-s", "0.05", "-o", tmp_path / "ape")
    s = json.loads((tmp_path / "ape" / "trajectory.json").read_text())
    g = json.loads((tmp_path / "map" / "graph.json").read_text())
    assert got["loop_closures"] == g["factors"]["ndt_loop"]
    assert got["map_points"] == g["input"]["map_points"]
    assert close(got["ape_rmse_cm"], s["ape"]["rmse"] * 100) and close(got["rpe_rmse_cm"], s["rpe"]["rmse"] * 100)
    assert got["ape_rmse_cm"] < 5.0  # the graph against the truth


@pytest.mark.slow
def test_dem_cross_section(tmp_path):
    got = run_example("dem_cross_section")
    cli("evaluate", "dem", SAMPLE / "dem" / "rig_cloud.laz", SAMPLE / "dem" / "dem.tif", "--auto-sections",
        "-o", tmp_path / "dem")
    s = json.loads((tmp_path / "dem" / "dem.json").read_text())
    assert got["count"] == s["count"] and got["excluded"] == s["excluded"]
    assert close(got["median_dz_cm"], s["median"] * 100) and close(got["rms_dz_cm"], s["rms"] * 100)
    for cs in s["cross_sections"]:
        name = cs["name"].replace("-", "_")
        assert got[f"{name}_points"] == cs["n_points"]
        assert close(got[f"{name}_median_dz_cm"], cs["dz"]["median"] * 100)
