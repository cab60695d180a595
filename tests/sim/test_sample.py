"""`simulate sample`: deterministic (same seed → same bytes) and complete."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from cli.main import app
from toolkit.sim.dataset import sha256
from toolkit.sim.mapping_dataset import MappingDatasetConfig
from toolkit.sim.sample import SAMPLE_LOOP, SampleMappingConfig, simulate_sample

pytestmark = pytest.mark.slow  # builds the bundled sample twice (~60 s)

REPO = Path(__file__).resolve().parents[2]
#: the bundled mapping part's pipeline (simulate, thin points / VLP-16 / bag) on 6 s of the loop
SHORT_MAPPING = SampleMappingConfig(dataset=MappingDatasetConfig(vlp16=True, waypoints=SAMPLE_LOOP, seconds=6.0))


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    a, b = tmp_path_factory.mktemp("a"), tmp_path_factory.mktemp("b")
    simulate_sample(a, seed=0, mapping=SHORT_MAPPING)
    simulate_sample(b, seed=0, mapping=SHORT_MAPPING)
    return a, b


def test_cli_writes_the_sample(tmp_path, monkeypatch):
    """`mirrorlidar simulate sample` drives simulate_sample (the parts are graded above)."""
    import toolkit.sim.sample as sample

    calls = []
    monkeypatch.setattr(sample, "simulate_sample", lambda out, seed=0, progress=None: calls.append((out, seed)))
    res = CliRunner().invoke(app, ["simulate", "sample", "-o", str(tmp_path / "s"), "--seed", "3"])
    assert res.exit_code == 0, res.output
    assert calls == [(str(tmp_path / "s"), 3)]


def test_same_seed_same_bytes(two_runs):
    a, b = two_runs
    fa, fb = _files(a), _files(b)
    assert fa.keys() == fb.keys()
    different = [k for k in fa if fa[k] != fb[k]]
    assert different == []


def test_sample_is_small_and_complete(two_runs):
    a, _ = two_runs
    files = _files(a)
    assert sum(len(v) for v in files.values()) < 30e6
    for need in ("capture/capture.pcap", "capture/truth.parquet", "calibration/calib.yaml", "calibration/gt.pcd",
                 "calibration/features.yaml", "calibration/truth.json", "calibration/station2.csv",
                 "calibration/exact/station1.csv", "dem/dem.tif", "dem/als.laz", "manifest.json",
                 "mapping/points.parquet", "mapping/map.yaml", "mapping/map_vlp16.yaml", "mapping/vlp16.pcap",
                 "mapping/odometry.bag", "mapping/truth_tum.txt", "mapping/odometry_filtered.csv"):
        assert need in files, need
    for manifest in [k for k in files if k.endswith("manifest.json")]:
        m = json.loads(files[manifest])
        base = a / Path(manifest).parent
        for name, info in m["files"].items():
            assert sha256(base / name) == info["sha256"], (manifest, name)
        assert "seed" in m and "versions" in m and "parameters" in m


def test_other_seed_differs(tmp_path):
    from toolkit.sim.capture import simulate_capture

    simulate_capture(tmp_path / "s0", seconds=0.05, seed=0)
    simulate_capture(tmp_path / "s1", seconds=0.05, seed=1)
    assert (tmp_path / "s0" / "capture.pcap").read_bytes() != (tmp_path / "s1" / "capture.pcap").read_bytes()


def test_committed_sample_matches_its_manifests():
    root = REPO / "sample_data"
    if not (root / "manifest.json").exists():
        pytest.skip("sample_data/ has not been generated")
    for manifest in root.rglob("manifest.json"):
        m = json.loads(manifest.read_text())
        for name, info in m["files"].items():
            assert (manifest.parent / name).stat().st_size == info["bytes"], name


def test_mapping_part_is_thinned_and_consistent(two_runs):
    """The thinned mapping part keeps its files, decimate 1 in the configs, and the bag's topics."""
    from toolkit.io.rosbag import list_topics, read_imu, read_odometry
    from toolkit.io.tables import read_table
    from toolkit.stages.map import load_config

    a, _ = two_runs
    m = json.loads((a / "mapping" / "manifest.json").read_text())["parameters"]
    th = m["sample_thinning"]
    assert 0 < th["points"]["points_kept"] < th["points"]["points_simulated"] / 4
    assert th["vlp16"]["packets_kept"] <= th["vlp16"]["packets_simulated"] / 5
    for name in ("map.yaml", "map_vlp16.yaml"):
        assert load_config(a / "mapping" / name).lidar.decimate == 1
    cols = read_table(a / "mapping" / "points.parquet")
    assert len(cols["t"]) == th["points"]["points_kept"] == m["n_points"]
    assert np.all(np.diff(cols["t"]) >= 0)
    np.testing.assert_allclose(cols["x"], np.round(cols["x"], 3), atol=0)
    bag = a / "mapping" / "odometry.bag"
    assert {"/odometry/filtered", "/husky_velocity_controller/odom", "/imu/data"} <= set(list_topics(bag))
    t_odo = read_odometry(bag, "/odometry/filtered")[0]
    assert 1 / np.median(np.diff(t_odo)) == pytest.approx(SHORT_MAPPING.odometry_hz, rel=0.1)
    assert 1 / np.median(np.diff(read_imu(bag, "/imu/data")[0])) == pytest.approx(SHORT_MAPPING.imu_hz, rel=0.1)


def test_committed_sample_has_a_closed_mapping_loop():
    """The bundled mapping part: ready configs, and a truth loop that ends where it started."""
    from toolkit.io.trajectory import read_tum
    from toolkit.stages.map import load_config

    root = REPO / "sample_data"
    if not (root / "mapping" / "manifest.json").exists():
        pytest.skip("sample_data/mapping has not been generated")
    total = sum(p.stat().st_size for p in root.rglob("*") if p.is_file())
    assert total <= 30e6  # issue #3
    for name in ("map.yaml", "map_vlp16.yaml"):
        cfg = load_config(root / "mapping" / name)
        assert cfg.trajectory.source == "csv" and cfg.lidar.decimate == 1
    truth = read_tum(root / "mapping" / "truth_tum.txt")
    xyz = truth.poses[:, :3, 3]
    assert np.linalg.norm(xyz[-1] - xyz[0]) < 0.5
    assert np.ptp(xyz[:, 0]) > 5 and np.ptp(xyz[:, 1]) > 3  # a loop, not a line
    m = json.loads((root / "mapping" / "manifest.json").read_text())["parameters"]
    assert m["path_length_m"] > 20


def test_capture_has_pps_edges_and_the_dem_cloud_classes(two_runs):
    """Fig. 7 needs PPS edges (a capture of >= 2 s); DEM cross sections mark non-ground by class."""
    from toolkit.io.clouds import read_cloud
    from toolkit.io.tables import read_table

    a, _ = two_runs
    enc = read_table(a / "capture" / "encoder_truth.parquet")
    pps = (np.asarray(enc["flags"]) & 4) > 0  # bit2: PPS line high (DESIGN.md §4)
    assert np.ptp(enc["t"]) >= 2.0 and np.count_nonzero(pps[1:] & ~pps[:-1]) >= 2
    truth = read_table(a / "capture" / "truth.parquet")
    from toolkit.sim.sample import CAPTURE_TRUTH_EVERY

    assert len(truth["t"]) > 10_000 and np.all(np.asarray(truth["packet"]) % CAPTURE_TRUTH_EVERY == 0)
    m = json.loads((a / "capture" / "manifest.json").read_text())
    assert m["parameters"]["sample_rewrites"]["truth.parquet"]["rows_kept"] == len(truth["t"])
    cls = read_cloud(a / "dem" / "rig_cloud.laz").fields["classification"]
    assert {1, 2} <= set(np.unique(cls).tolist()) and np.mean(cls == 2) > 0.5
    gt = read_cloud(a / "calibration" / "gt.pcd")
    assert b"DATA binary_compressed" in (a / "calibration" / "gt.pcd").read_bytes()[:400] and len(gt.xyz) > 100_000
