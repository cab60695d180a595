"""Issue 17's "Done when" without any initial pose: the simulator's 5-station experiment with
encoder harmonics of 0.05° (first) and 0.02° (second), 2 cm range noise, no pose_tait_bryan
for any station and no initial mirror, the whole world turned 137° and shifted (so that the
stations' headings are nowhere near a grid value or zero).

Through the CLI: validation stations (noise-free logs) within RMS ≤ 2 mm / p95 ≤ 4 mm of the
truth in the Livox frame, calibration stations within 3 mm; the JSON records the floor's
azimuth search and each station's upright search with its margin.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from cli.main import app
from toolkit.calibration.upright_search import MIN_MARGIN
from toolkit.geometry.tait_bryan import pose_from_tait_bryan, rot_z, tait_bryan_from_pose
from toolkit.io.calibration_file import load_calibration
from toolkit.io.clouds import read_cloud, write_cloud
from toolkit.io.csvlog import read_log
from toolkit.sim.calibration_dataset import CalibrationDatasetConfig, simulate_calibration

pytestmark = pytest.mark.slow  # simulates and calibrates 5 stations searched from nothing (~1–2 min)

HARMONICS_DEG = (0.05, 0.03, 0.01, -0.02)


def turn_world(out, heading_deg: float, shift) -> None:
    """Move the ground truth and the true station poses by one rigid motion (the logs, in the
    station frames, stay as they are)."""
    G = np.eye(4)
    G[:3, :3] = rot_z(np.radians(heading_deg))
    G[:3, 3] = shift
    P = np.asarray(read_cloud(out / "gt.pcd").xyz, dtype=float)
    write_cloud(out / "gt.pcd", P @ G[:3, :3].T + G[:3, 3])
    truth = json.loads((out / "truth.json").read_text())
    for v in truth["stations"].values():
        v["pose_tait_bryan"] = [float(x) for x in tait_bryan_from_pose(G @ pose_from_tait_bryan(v["pose_tait_bryan"]))]
    (out / "truth.json").write_text(json.dumps(truth))


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    out = tmp_path_factory.mktemp("noposes")
    cfg = CalibrationDatasetConfig(seconds_per_station=1.0, tls_step_deg=0.3, gt_voxel_m=0.05, write_e57=False,
                                   write_truth_tables=False, write_pcap=False, initial_poses=False,
                                   encoder_harmonics_deg=HARMONICS_DEG)
    simulate_calibration(out, seed=0, cfg=cfg)
    turn_world(out, 137.0, (5.0, -3.0, 0.4))
    conf = yaml.safe_load((out / "calib.yaml").read_text())
    assert all("pose_tait_bryan" not in s for s in conf["stations"] + conf["validation"])
    conf["solver"]["voxel_m"] = 0.05  # enough points per station for the harmonics
    (out / "calib.yaml").write_text(yaml.safe_dump(conf))
    result = CliRunner().invoke(app, ["calibrate", str(out / "calib.yaml"), "-o", str(out / "calib.json")])
    assert result.exit_code == 0, result.output
    return out, result


def test_no_initial_poses_reach_the_noise_floor(rig):
    out, _ = rig
    truth, calib = load_calibration(out / "truth.json"), load_calibration(out / "calib.json")
    for name in truth.model_extra["validation_stations"]:
        ex = read_log(out / "exact" / f"station{name[1:]}.csv")
        raw = np.column_stack([ex["x"], ex["y"], ex["z"]])
        e = np.linalg.norm(calib.project(raw, ex["angle"]) - truth.project(raw, ex["angle"]), axis=1)
        rms, p95 = np.sqrt(np.mean(e**2)), np.percentile(e, 95)
        assert rms <= 2e-3 and p95 <= 4e-3, (name, rms, p95)
        err = np.linalg.norm(calib.station_pose(name)[:3, 3] - truth.station_pose(name)[:3, 3])
        assert err <= 6e-3, (name, err)  # eq. 3 with the calibration fixed
    for name in truth.model_extra["calibration_stations"]:
        err = np.linalg.norm(calib.station_pose(name)[:3, 3] - truth.station_pose(name)[:3, 3])
        assert err <= 3e-3, (name, err)
    np.testing.assert_allclose(np.degrees(calib.encoder_harmonics), HARMONICS_DEG, atol=0.008)


def test_the_json_records_the_floor_and_upright_searches(rig):
    out, result = rig
    data = json.loads((out / "calib.json").read_text())
    searches = data["initial_search"]
    assert set(searches) == {"calibration", "s1", "s4", "s5"}
    floor = searches["calibration"]["floor"]
    assert floor["used"] and floor["share"] > 0.5 and len(floor["shares"]) == 36
    for name in ("s2", "s3"):
        up = searches["calibration"]["stations"][name]["global_search"]
        assert up["method"] == "upright" and up["margin"] >= MIN_MARGIN and up["candidates"] >= 2
    for name in ("s1", "s4", "s5"):
        assert searches[name]["stations"][name]["global_search"]["method"] == "upright"
    assert "pose search calibration" in result.output
