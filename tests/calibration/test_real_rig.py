"""Issue 17's "Done when" on the simulator: encoder harmonics of 0.05° (first) and 0.02°
(second), 2 cm range noise, initial poses off by 1 m and 30° of heading, no initial mirror.

Through the CLI: validation stations (noise-free logs) within RMS ≤ 2 mm / p95 ≤ 4 mm of the
truth in the Livox frame, calibration stations within 3 mm; the JSON carries the harmonics,
the initial search and the observability figures.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from cli.main import app
from toolkit.io.calibration_file import load_calibration
from toolkit.io.csvlog import read_log, write_log
from toolkit.sim.calibration_dataset import CalibrationDatasetConfig, simulate_calibration

HARMONICS_DEG = (0.05, 0.03, 0.01, -0.02)  # first harmonic |0.058°|, second |0.022°|


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    out = tmp_path_factory.mktemp("realrig")
    cfg = CalibrationDatasetConfig(seconds_per_station=1.0, tls_step_deg=0.3, gt_voxel_m=0.05, write_e57=False,
                                   write_truth_tables=False, write_pcap=False, initial_offset_m=1.0,
                                   initial_heading_deg=30.0, encoder_harmonics_deg=HARMONICS_DEG)
    simulate_calibration(out, seed=0, cfg=cfg)
    conf = yaml.safe_load((out / "calib.yaml").read_text())
    conf["solver"]["voxel_m"] = 0.05  # enough points per station for the harmonics (see the README)
    (out / "calib.yaml").write_text(yaml.safe_dump(conf))
    result = CliRunner().invoke(app, ["calibrate", str(out / "calib.yaml"), "-o", str(out / "calib.json")])
    assert result.exit_code == 0, result.output
    return out, result


def _livox_errors(out, calib, truth, name):
    ex = read_log(out / "exact" / f"station{name[1:]}.csv")
    raw = np.column_stack([ex["x"], ex["y"], ex["z"]])
    return np.linalg.norm(calib.project(raw, ex["angle"]) - truth.project(raw, ex["angle"]), axis=1)


@pytest.mark.slow
def test_rough_poses_and_harmonics_reach_the_noise_floor(rig):
    out, _ = rig
    truth, calib = load_calibration(out / "truth.json"), load_calibration(out / "calib.json")
    assert len(truth.encoder_harmonics) == 4
    for name in truth.model_extra["validation_stations"]:
        e = _livox_errors(out, calib, truth, name)
        rms, p95 = np.sqrt(np.mean(e**2)), np.percentile(e, 95)
        assert rms <= 2e-3 and p95 <= 4e-3, (name, rms, p95)
    for name in truth.model_extra["calibration_stations"]:
        err = np.linalg.norm(calib.station_pose(name)[:3, 3] - truth.station_pose(name)[:3, 3])
        assert err <= 3e-3, (name, err)
    np.testing.assert_allclose(np.degrees(calib.encoder_harmonics), HARMONICS_DEG, atol=0.006)


@pytest.mark.slow
def test_the_json_records_search_harmonics_and_observability(rig):
    out, result = rig
    data = json.loads((out / "calib.json").read_text())
    assert data["covariance_parameters"][-4:] == ["a1", "b1", "a2", "b2"] and len(data["covariance"]) == 12
    search = data["initial_search"]["calibration"]
    # every azimuth tried × 7 headings (±45° every 15°) × 2 stations
    assert search["hypotheses"] == 14 * len(search["azimuths_deg"]) and search["margin"] > 0.1
    assert search["score"] > 0.9
    assert set(search["stations"]) == {"s2", "s3"}
    # the azimuth came from the floors (the whole circle tried), the joint search refined it
    floor = search["floor"]
    assert floor["used"] and len(floor["azimuths_deg"]) == len(floor["shares"]) >= 12
    assert abs((floor["azimuth_deg"] - search["azimuth_deg"] + 180) % 360 - 180) < 3.0
    assert len(search["azimuths_deg"]) == len(search["azimuth_scores"]) >= 3
    obs = data["observability"]
    assert obs["condition_number"] < 1e6 and len(obs["ground_truth"]["normal_eigenvalues"]) == 3
    assert all(v["inlier_share"] > 0.9 for v in obs["stations"].values())
    assert "pose search calibration" in result.output and "encoder harmonics" in result.output


@pytest.mark.slow
def test_a_ten_point_station_log_is_one_line_exit_2(rig, tmp_path):
    out, _ = rig
    cols = read_log(out / "station2.csv")
    write_log(tmp_path / "tiny.csv", {k: v[:10] for k, v in cols.items()})
    conf = yaml.safe_load((out / "calib.yaml").read_text())
    conf["ground_truth"] = str(out / "gt.pcd")
    conf["stations"][0]["log"] = str(tmp_path / "tiny.csv")
    conf["stations"][1]["log"] = str(out / conf["stations"][1]["log"])
    conf["validation"] = []
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(conf))
    result = CliRunner().invoke(app, ["calibrate", str(tmp_path / "c.yaml"), "-o", str(tmp_path / "c.json")])
    assert result.exit_code == 2, result.output
    assert "only 10 usable points" in result.output and not (tmp_path / "c.json").exists()


@pytest.mark.slow
def test_the_json_says_how_much_the_harmonics_change_the_residual(rig):
    """harmonics_effect: the residual with the estimated harmonics is below the one with them set
    to zero (mirror and poses held), and the displacement they cause matches the one measured
    independently on the validation stations' exact logs (calibrated model, harmonics on vs off)."""
    out, result = rig
    eff = json.loads((out / "calib.json").read_text())["harmonics_effect"]
    assert eff["rms_with_m"] < eff["rms_without_m"] and eff["n_with"] > 10_000
    calib = load_calibration(out / "calib.json")
    bare = calib.model_copy(update={"encoder_harmonics": []})
    moved = []
    for name in load_calibration(out / "truth.json").model_extra["validation_stations"]:
        ex = read_log(out / "exact" / f"station{name[1:]}.csv")
        raw = np.column_stack([ex["x"], ex["y"], ex["z"]])
        moved.append(np.linalg.norm(calib.project(raw, ex["angle"]) - bare.project(raw, ex["angle"]), axis=1))
    independent = float(np.sqrt(np.mean(np.concatenate(moved) ** 2)))
    assert independent > 2e-3  # harmonics of 0.058° / 0.022° at 3-40 m
    assert 0.6 < eff["moved_rms_m"] / independent < 1.6, (eff, independent)
    assert "residual with / without" in result.output
