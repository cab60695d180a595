"""`simulate mapping` → `mirrorlidar map` end to end on a shortened NPP loop, graded against truth.

The dataset is the rig simulator's real output (Livox Risley pattern reflected by the spinning
mirror, encoder-derived angles, 2 cm range noise), the robot's EKF odometry and AHRS in a ROS
bag and a CSV, and the truth trajectory; the map is run through the CLI with the written
map.yaml. Issue 6: APE ≤ 5 cm and ≥ 5× better than the EKF alone, map median ≤ 2 cm.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from cli.main import app
from toolkit.evaluation.trajectory import ape_rmse_interpolated
from toolkit.io.clouds import read_cloud
from toolkit.io.trajectory import read_tum
from toolkit.unwarp import Trajectory

pytestmark = pytest.mark.slow  # simulates and maps a whole dataset (~80 s)

LOOP = "10,10;17.5,10;17.5,13.5;10,13.5;10,10"


def _traj(path) -> Trajectory:
    t = read_tum(path)
    return Trajectory(t.t, t.poses)




@pytest.fixture(scope="module")
def mapped(tmp_path_factory):
    data = tmp_path_factory.mktemp("mapping_ds")
    out = tmp_path_factory.mktemp("mapping_out")
    runner = CliRunner()
    r = runner.invoke(app, ["simulate", "mapping", "--waypoints", LOOP, "-o", str(data)])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["map", str(data / "map.yaml"), "-o", str(out)])
    assert r.exit_code == 0, r.output
    return data, out


def test_dataset_files_and_manifest(mapped):
    data, _ = mapped
    manifest = json.loads((data / "manifest.json").read_text())
    assert manifest["kind"] == "mapping" and manifest["truth"] == ["truth_tum.txt"]
    for name in ("points.parquet", "calibration.json", "odometry.bag", "odometry_filtered.csv", "truth_tum.txt",
                 "map.yaml"):
        assert name in manifest["files"], name
    assert 20.0 < manifest["parameters"]["path_length_m"] < 22.0
    from toolkit.io.rosbag import list_topics, read_imu, read_odometry

    topics = list_topics(data / "odometry.bag")
    assert {"/odometry/filtered", "/husky_velocity_controller/odom", "/imu/data"} <= set(topics)
    t_odo, poses, _ = read_odometry(data / "odometry.bag", "/odometry/filtered")
    csv = np.loadtxt(data / "odometry_filtered.csv", delimiter=",", skiprows=1)
    np.testing.assert_allclose(t_odo, csv[:, 0], atol=1e-6)
    np.testing.assert_allclose(poses[:, :3, 3], csv[:, 1:4], atol=1e-6)
    t_imu = read_imu(data / "odometry.bag", "/imu/data")[0]
    assert 95 < 1 / np.median(np.diff(t_imu)) < 105
    truth = _traj(data / "truth_tum.txt")
    assert truth.t[0] == pytest.approx(t_odo[0], abs=0.02)  # one clock for everything


def test_trajectory_accuracy(mapped):
    data, out = mapped
    truth = _traj(data / "truth_tum.txt")
    csv = np.loadtxt(data / "odometry_filtered.csv", delimiter=",", skiprows=1)
    ape_ekf = ape_rmse_interpolated(Trajectory.from_tum(csv), truth)
    ape_map = ape_rmse_interpolated(_traj(out / "trajectory_tum.txt"), truth)
    assert ape_map <= 0.05
    assert ape_ekf >= 5 * ape_map


def test_map_on_truth_surface_with_fields(mapped):
    import open3d as o3d

    from toolkit.sim.scenes import build_scene

    data, out = mapped
    cloud = read_cloud(out / "map.ply")
    assert {"submap_id", "t"} <= set(cloud.fields)
    d = build_scene("npp").raycaster.compute_distance(o3d.core.Tensor(cloud.xyz.astype(np.float32))).numpy()
    assert np.median(d) <= 0.02
    g = json.loads((out / "graph.json").read_text())
    assert cloud.fields["submap_id"].max() == len(g["nodes"]) - 1
    truth = _traj(data / "truth_tum.txt")
    assert truth.t[0] - 1 <= cloud.fields["t"].min() and cloud.fields["t"].max() <= truth.t[-1] + 1
    assert g["factors"]["ndt_loop"] >= 1 and g["factors"]["ahrs"] == len(g["nodes"])


def test_bad_config_is_one_line_exit_2(mapped, tmp_path):
    data, _ = mapped
    bad = tmp_path / "bad.yaml"
    bad.write_text((data / "map.yaml").read_text().replace("submap_distance_m: 1.5", "submap_distance_m: -1"))
    r = CliRunner().invoke(app, ["map", str(bad), "-o", str(tmp_path / "o")])
    assert r.exit_code == 2
    assert "submap_distance_m" in r.output and len(r.output.strip().splitlines()) == 1
    missing = tmp_path / "missing.yaml"
    missing.write_text((data / "map.yaml").read_text().replace("points.parquet", "nope.parquet"))
    r = CliRunner().invoke(app, ["map", str(missing), "-o", str(tmp_path / "o")])
    assert r.exit_code == 2 and "nope.parquet" in r.output


def test_vlp16_stream_maps_with_the_same_pipeline(tmp_path):
    """The VLP-16 beside the rig (Fig. 9–18): its pcap through `map` with map_vlp16.yaml."""
    import open3d as o3d

    from toolkit.sim.scenes import build_scene

    data, out = tmp_path / "ds", tmp_path / "out"
    runner = CliRunner()
    r = runner.invoke(app, ["simulate", "mapping", "--waypoints", LOOP, "--seconds", "9", "--vlp16",
                            "-o", str(data)])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["map", str(data / "map_vlp16.yaml"), "-o", str(out)])
    assert r.exit_code == 0, r.output
    g = json.loads((out / "graph.json").read_text())
    assert g["input"]["lidar_kind"] == "vlp16" and len(g["nodes"]) >= 2
    assert len(g["ndt"]["accepted"]) >= 1
    cloud = read_cloud(out / "map.ply")
    d = build_scene("npp").raycaster.compute_distance(o3d.core.Tensor(cloud.xyz.astype(np.float32))).numpy()
    # 9 s, no loop: a few centimetres (a wrong sensor frame or clock gives tens of centimetres)
    assert np.median(d) <= 0.035
    truth = _traj(data / "truth_tum.txt")
    est = _traj(out / "trajectory_tum.txt")
    err = np.linalg.norm(est.positions - truth.interpolate(est.t)[:, :3, 3], axis=1)
    assert np.max(err) < 0.05


def test_trajectory_sources_from_the_bag(mapped, tmp_path):
    """`bag` reads the filtered odometry; `ekf` re-runs the built-in EKF on wheel odometry + IMU."""
    from toolkit.stages.map import ekf_from_bag, load_config, trajectory_from_bag

    data, _ = mapped
    for source in ("bag", "ekf"):
        cfg_path = tmp_path / f"{source}.yaml"
        cfg_path.write_text((data / "map.yaml").read_text()
                            .replace("  source: csv ", f"  source: {source} ")
                            .replace("points.parquet", str(data / "points.parquet"))
                            .replace("calibration.json", str(data / "calibration.json"))
                            .replace("odometry_filtered.csv", str(data / "odometry_filtered.csv"))
                            .replace("odometry.bag", str(data / "odometry.bag")))
        cfg = load_config(cfg_path)
        traj = trajectory_from_bag(cfg.trajectory) if source == "bag" else ekf_from_bag(cfg.trajectory)
        csv = Trajectory.from_tum(np.loadtxt(data / "odometry_filtered.csv", delimiter=",", skiprows=1))
        err = np.linalg.norm(traj.positions - csv.interpolate(traj.t)[:, :3, 3], axis=1)
        assert np.max(err) < 1e-3, source
    truth = _traj(data / "truth_tum.txt")
    assert np.max(np.linalg.norm(traj.positions - truth.interpolate(traj.t)[:, :3, 3], axis=1)) > 0.02
