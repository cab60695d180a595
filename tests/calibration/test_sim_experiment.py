"""Issue 5's "Done when" on the simulator's 5-station parking experiment, through the CLI.

2 cm range noise, initial poses ~5 cm / 0.5° off, no initial mirror: the calibration projects
the noise-free validation logs within RMS ≤ 2 mm and p95 ≤ 4 mm of the truth in the Livox frame,
and the calibration stations land within 3 mm. Both mirror models are fitted to the same data.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from cli.main import app
from toolkit.geometry.mirror import project
from toolkit.io.calibration_file import load_calibration
from toolkit.io.csvlog import read_log
from toolkit.sim.calibration_dataset import CalibrationDatasetConfig, simulate_calibration

pytestmark = pytest.mark.slow  # simulates and calibrates (~13 s)


@pytest.fixture(scope="module")
def experiment(tmp_path_factory):
    out = tmp_path_factory.mktemp("simcal")
    cfg = CalibrationDatasetConfig(seconds_per_station=1.0, tls_step_deg=0.3, gt_voxel_m=0.05,
                                   write_e57=False, write_truth_tables=False)
    simulate_calibration(out, seed=0, cfg=cfg)
    result = CliRunner().invoke(app, ["calibrate", str(out / "calib.yaml"), "-o", str(out / "calib.json"),
                                      "--compare-models"])
    assert result.exit_code == 0, result.output
    return out, result


def test_validation_logs_project_within_2mm_of_truth(experiment):
    out, _ = experiment
    truth = load_calibration(out / "truth.json")
    calib = load_calibration(out / "calib.json")
    assert calib.model == "physical"
    for name in truth.model_extra["validation_stations"]:
        ex = read_log(out / "exact" / f"station{name[1:]}.csv")
        raw = np.column_stack([ex["x"], ex["y"], ex["z"]])
        P_true = project(raw, ex["angle"], np.array(truth.mirror_plane), truth.axis_pose())
        e = np.linalg.norm(calib.project(raw, ex["angle"]) - P_true, axis=1)
        rms, p95 = np.sqrt(np.mean(e**2)), np.percentile(e, 95)
        assert rms <= 2e-3 and p95 <= 4e-3, (name, rms, p95)


def test_station_positions_within_3mm(experiment):
    out, _ = experiment
    truth = load_calibration(out / "truth.json")
    calib = load_calibration(out / "calib.json")
    for name in truth.model_extra["calibration_stations"]:
        err = np.linalg.norm(calib.station_pose(name)[:3, 3] - truth.station_pose(name)[:3, 3])
        assert err <= 3e-3, (name, err)
        assert calib.stations[name].model_extra["role"] == "calibration"
    for name in truth.model_extra["validation_stations"]:  # eq. 3, reported separately
        err = np.linalg.norm(calib.station_pose(name)[:3, 3] - truth.station_pose(name)[:3, 3])
        assert err <= 6e-3, (name, err)
        assert calib.stations[name].model_extra["role"] == "validation"


def test_physical_model_fits_the_simulation_better_and_cli_reports_it(experiment):
    out, result = experiment
    data = json.loads((out / "calib.json").read_text())
    cmp = data["model_comparison"]
    assert cmp["better"] == "physical"
    assert cmp["paper"]["rms_m"] > 1.2 * cmp["physical"]["rms_m"]
    assert cmp["paper"]["validation_rms_m"] > cmp["physical"]["validation_rms_m"]
    assert "better model" in result.output and "it   1" in result.output
    assert len(data["covariance"]) == 8 + len(data["encoder_harmonics"]) and data["n_correspondences"] > 1000


def test_bad_config_is_one_line_exit_2(tmp_path):
    bad = tmp_path / "calib.yaml"
    bad.write_text("ground_truth: gt.pcd\nstations:\n- {name: s2, log: s2.csv, pose_tait_bryan: [1, 2]}\n")
    result = CliRunner().invoke(app, ["calibrate", str(bad), "-o", str(tmp_path / "c.json")])
    assert result.exit_code == 2
    assert "stations[0].pose_tait_bryan" in result.output and not (tmp_path / "c.json").exists()


def test_lost_station_fails_with_one_line(experiment, tmp_path):
    import yaml

    out, _ = experiment
    cfg = yaml.safe_load((out / "calib.yaml").read_text())
    cfg["ground_truth"] = str(out / "gt.pcd")
    for s in cfg["stations"]:
        s["log"] = str(out / s["log"])
        s["pose_tait_bryan"][0] += 100.0  # 100 m away from the scene
    cfg["validation"] = []
    path = tmp_path / "far.yaml"
    path.write_text(yaml.safe_dump(cfg))
    result = CliRunner().invoke(app, ["calibrate", str(path), "-o", str(tmp_path / "c.json"), "-q"])
    assert result.exit_code == 1
    assert "did not converge" in result.output and "correspondences" in result.output
    assert not (tmp_path / "c.json").exists()
