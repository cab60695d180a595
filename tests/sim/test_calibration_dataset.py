"""The simulated calibration experiment: logs, ground truth, config, features and truth agree."""

from __future__ import annotations

import json

import numpy as np
import open3d as o3d
import pytest
import yaml

from toolkit.constants import COUNTS_PER_REV
from toolkit.geometry.plane import fit_plane_pca
from toolkit.geometry.tait_bryan import pose_from_tait_bryan
from toolkit.io.calibration_file import load_calibration
from toolkit.io.clouds import read_cloud
from toolkit.io.csvlog import read_log
from toolkit.sim.calibration_dataset import CalibrationDatasetConfig, simulate_calibration
from toolkit.sim.scenes import build_scene

pytestmark = pytest.mark.slow  # simulates a calibration experiment (~14 s)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("calib")
    cfg = CalibrationDatasetConfig(seconds_per_station=0.3, decimate=3, tls_step_deg=0.4, gt_voxel_m=0.05,
                                   write_e57=True)
    simulate_calibration(out, seed=2, cfg=cfg)
    return out


@pytest.fixture(scope="module")
def scene():
    return build_scene("parking", seed=2)


def _plane_distance(scene, W):
    """Exact (float64) distance of points to the plane of their nearest scene triangle."""
    rc = o3d.t.geometry.RaycastingScene()
    rc.add_triangles(o3d.core.Tensor(scene.vertices.astype(np.float32)), o3d.core.Tensor(scene.triangles.astype(np.uint32)))
    ans = rc.compute_closest_points(o3d.core.Tensor(W.astype(np.float32)))
    tri = scene.triangles[ans["primitive_ids"].numpy().astype(np.int64)]
    v0, v1, v2 = (scene.vertices[tri[:, k]] for k in range(3))
    n = np.cross(v1 - v0, v2 - v0)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return np.abs(np.einsum("ij,ij->i", W - v0, n))


def test_exact_logs_project_onto_the_scene(dataset, scene):
    calib = load_calibration(dataset / "truth.json")
    for name in ("s1", "s2", "s3", "s4", "s5"):
        log = read_log(dataset / "exact" / f"station{name[1:]}.csv")
        xyz = np.column_stack([log["x"], log["y"], log["z"]])
        W = calib.project(xyz, log["angle"], calib.station_pose(name))
        assert np.percentile(_plane_distance(scene, W), 99) < 1e-4  # logs keep 1 µm


def test_noisy_logs_have_livox_noise(dataset):
    calib = load_calibration(dataset / "truth.json")
    log = read_log(dataset / "station2.csv")
    exact = read_log(dataset / "exact" / "station2.csv")
    np.testing.assert_array_equal(log["t"], exact["t"])
    xyz = np.column_stack([log["x"], log["y"], log["z"]])
    assert np.all(np.abs(xyz * 1000 - np.rint(xyz * 1000)) < 1e-6)  # packet resolution 1 mm
    r = np.linalg.norm(xyz, axis=1) - np.linalg.norm(np.column_stack([exact["x"], exact["y"], exact["z"]]), axis=1)
    assert r.std() == pytest.approx(0.02, rel=0.1)
    # host-side angle: interpolated encoder counts, within a count or two of the truth
    dth = (log["angle"] - exact["angle"] + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(dth).max() < 2.5 * 2 * np.pi / COUNTS_PER_REV
    P = calib.project(xyz, log["angle"], calib.station_pose("s2"))
    Q = calib.project(np.column_stack([exact["x"], exact["y"], exact["z"]]), exact["angle"], calib.station_pose("s2"))
    assert np.median(np.linalg.norm(P - Q, axis=1)) < 0.04


def test_config_follows_design_and_initial_poses_are_off(dataset):
    cfg = yaml.safe_load((dataset / "calib.yaml").read_text())
    assert cfg["ground_truth"] == "gt.pcd" and "initial" not in cfg
    assert [s["name"] for s in cfg["stations"]] == ["s2", "s3"]
    assert [s["name"] for s in cfg["validation"]] == ["s1", "s4", "s5"]
    truth = json.loads((dataset / "truth.json").read_text())
    for s in cfg["stations"] + cfg["validation"]:
        assert (dataset / s["log"]).exists()
        A = pose_from_tait_bryan(s["pose_tait_bryan"])
        B = pose_from_tait_bryan(truth["stations"][s["name"]]["pose_tait_bryan"])
        assert np.linalg.norm(A[:3, 3] - B[:3, 3]) == pytest.approx(0.05, abs=1e-5)
        ang = np.degrees(np.arccos(np.clip((np.trace(A[:3, :3].T @ B[:3, :3]) - 1) / 2, -1, 1)))
        assert ang == pytest.approx(0.5, abs=0.01)


def test_ground_truth_is_tls_like(dataset, scene):
    gt = read_cloud(dataset / "gt.pcd")
    d = _plane_distance(scene, gt.xyz)
    assert np.median(d) < 0.002  # 1 mm + 10 ppm noise, averaged in voxels
    e57 = read_cloud(dataset / "gt.e57")
    np.testing.assert_allclose(e57.xyz, gt.xyz, atol=1e-5)


def test_features_are_planar_at_table1_distances(dataset, scene):
    feats = yaml.safe_load((dataset / "features.yaml").read_text())["features"]
    assert [f["name"] for f in feats] == list("ABCDEF")
    gt = read_cloud(dataset / "gt.pcd").xyz
    centre = np.mean([scene.stations["s2"][:3], scene.stations["s3"][:3]], axis=0)
    for f, nominal in zip(feats, (55, 6, 4, 4, 16, 35), strict=True):
        lo, hi = np.array(f["box"][:3]), np.array(f["box"][3:])
        P = gt[np.all((gt >= lo) & (gt <= hi), axis=1)]
        assert len(P) > 50, f["name"]
        normal, _, ev = fit_plane_pca(P)
        assert np.sqrt(ev.min()) < 0.004, f["name"]
        assert np.linalg.norm(P.mean(axis=0) - centre) == pytest.approx(nominal, rel=0.25), f["name"]


def test_station_pcaps_hold_the_logged_points(dataset):
    from toolkit.io import livox as livox_io
    from toolkit.io import pcap as pcap_io

    rows = [b["livox"].rows(1318)[1] for b in pcap_io.iter_streams(dataset / "station2.pcap")]
    xyz = livox_io.decode_livox_packets(np.concatenate(rows)).points_xyz().reshape(-1, 3)
    got = {tuple(v) for v in np.rint(xyz[np.any(xyz != 0, axis=1)] * 1000).astype(np.int64)}
    log = read_log(dataset / "station2.csv")
    logged = np.rint(np.column_stack([log["x"], log["y"], log["z"]]) * 1000).astype(np.int64)
    # the log keeps every 3rd point; nearly all are in the capture (a few packets are dropped)
    assert np.mean([tuple(v) in got for v in logged]) > 0.99
