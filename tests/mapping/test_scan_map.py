"""`mirrorlidar map --scans DIR` and `--bag FILE` end to end on simulated sequences (issue 16):
checked odometry + GICP + factor graph, outputs as DESIGN.md §4 promises; the map's planar
thickness measure (the real IMM scans are in test_imm.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from cli.main import app
from toolkit.geometry.trajectory import Trajectory


@pytest.fixture(scope="module")
def scan_folder(tmp_path_factory, npp_scene):
    """The first 30 scans of the fast-turn loop (a zig-zag of 45° turns) as a PCD folder."""
    from toolkit.sim.mapping_dataset import ScanSequence, fast_turn_sequence, write_scan_folder

    seq = fast_turn_sequence(seed=5, n_rays=15_000, scene=npp_scene)
    n = 30
    short = ScanSequence(seq.scans[:n], seq.times[:n] + 100.0,
                         Trajectory(seq.times[:n] + 100.0, seq.truth.poses[:n]))
    return write_scan_folder(tmp_path_factory.mktemp("scans"), short), short


def _read_tum(path):
    from toolkit.io.trajectory import read_tum

    return read_tum(path)


@pytest.mark.slow
def test_map_scan_folder_cli(scan_folder, tmp_path):
    folder, seq = scan_folder
    (folder / "truth_tum.txt").rename(tmp_path / "truth_tum.txt")  # not a scan; keep the folder to scans
    out = tmp_path / "out"
    res = CliRunner().invoke(app, ["map", "--scans", str(folder), "-o", str(out)])
    assert res.exit_code == 0, res.output
    for name in ("trajectory_tum.txt", "map.ply", "map.laz", "graph.json", "health.json", "stage.json"):
        assert (out / name).is_file(), name
    traj = _read_tum(out / "trajectory_tum.txt")
    np.testing.assert_allclose(traj.t, seq.times)  # one pose per scan, at its time (times.txt)
    # the map frame is the first scan's frame: compare with the truth expressed in it
    rel = np.einsum("ij,njk->nik", np.linalg.inv(seq.truth.poses[0]), seq.truth.poses)
    err = np.linalg.norm(traj.poses[:, :3, 3] - rel[:, :3, 3], axis=1)
    assert np.max(err) <= 0.05
    health = json.loads((out / "health.json").read_text())
    assert health["failed"] == [] and len(health["per_frame"]) == len(seq.times)
    assert len(health["recovered"]) >= 2  # the zig-zag's 45° turns were recovered
    graph = json.loads((out / "graph.json").read_text())
    assert len(graph["nodes"]) == len(seq.times) and graph["factors"]["ndt_consecutive"] >= len(seq.times) - 1
    from toolkit.io.clouds import read_cloud

    m = read_cloud(out / "map.laz")
    assert {"node_id", "t"} <= set(m.fields) and len(m.xyz) > 10_000
    assert set(np.unique(np.round(m.fields["t"], 3))) <= set(np.round(seq.times, 3))
    stage = json.loads((out / "stage.json").read_text())
    assert stage["command"][:3] == ["mirrorlidar", "map", "--scans"]


def test_map_scan_folder_errors(tmp_path):
    res = CliRunner().invoke(app, ["map", "--scans", str(tmp_path / "none"), "-o", str(tmp_path / "o")])
    assert res.exit_code == 2 and "scan folder not found" in res.output
    res = CliRunner().invoke(app, ["map", "--scans", str(tmp_path), "--scan-period", "0", "-o", str(tmp_path / "o")])
    assert res.exit_code == 2 and "--scan-period-s" in res.output and "greater than 0" in res.output


def test_map_scans_odometry_options_reach_the_odometry(tmp_path, monkeypatch):
    """--odometry-min-fitness and --grid-radius-m (what stop-and-go scans metres apart need, as
    the IMM scans) are the checked odometry's options, and are recorded in stage.json's command."""
    import toolkit.mapping.scan_map as scan_map
    from toolkit.io.clouds import write_cloud

    for i in range(3):
        write_cloud(tmp_path / "scans" / f"s{i}.ply", np.random.default_rng(i).uniform(-5, 5, (200, 3)))
    seen = {}

    def fake_map_scans(frames, priors, options, odometry, progress=None):
        seen["odometry"] = odometry
        raise ValueError("stopped after the options were seen")

    monkeypatch.setattr(scan_map, "map_scans", fake_map_scans)
    res = CliRunner().invoke(app, ["map", "--scans", str(tmp_path / "scans"), "--odometry-min-fitness", "0.3",
                                   "--grid-radius-m", "10", "-o", str(tmp_path / "o")])
    assert res.exit_code == 2 and "stopped after the options were seen" in res.output
    assert seen["odometry"].min_fitness == 0.3 and seen["odometry"].grid_radius_m == 10.0
    assert not seen["odometry"].search_every_frame
    res = CliRunner().invoke(app, ["map", "--scans", str(tmp_path / "scans"), "--grid-radius-m", "10",
                                   "--search-every-scan", "-o", str(tmp_path / "o")])
    assert res.exit_code == 2 and seen["odometry"].search_every_frame
    res = CliRunner().invoke(app, ["map", "--scans", str(tmp_path / "scans"), "--search-every-scan",
                                   "-o", str(tmp_path / "o")])  # nothing to search with: said, not ignored
    assert res.exit_code == 2 and "--search-every-scan needs --grid-radius-m > 0" in res.output
    res = CliRunner().invoke(app, ["map", "--scans", str(tmp_path / "scans"), "--grid-radius-m", "-1",
                                   "-o", str(tmp_path / "o")])
    assert res.exit_code == 2 and "--grid-radius-m" in res.output and "Traceback" not in res.output
    res = CliRunner().invoke(app, ["map", "CONFIG.yaml", "--grid-radius-m", "5", "-o", str(tmp_path / "o")])
    assert res.exit_code == 2 and "--grid-radius-m needs --scans" in res.output



@pytest.mark.slow
def test_failed_scans_without_the_search_point_to_it(tmp_path, caplog):
    # a scan that cannot be registered is reported failed; with the correlative search off (the
    # default) the run says which options find scans metres apart, on the terminal and in stage.json
    from tests.mapping.test_recovery import _box_room
    from toolkit.io.clouds import write_cloud
    from toolkit.stages.map import GRID_HINT

    rng = np.random.default_rng(6)
    room = _box_room(rng, 3000)
    for k in range(4):
        T = np.eye(4)
        T[:3, 3] = [0.3 * k - 2.0, 0.0, 1.5]
        pts = (room - T[:3, 3]) if k != 2 else rng.uniform(-6, 6, (1500, 3))  # scan 2: no structure
        write_cloud(tmp_path / "scans" / f"s{k}.pcd", pts)
        with open(tmp_path / "scans" / f"s{k}.pcd", "ab") as f:  # a quirk of every scan: counted once
            f.write(b"\0" * 8)
    res = CliRunner().invoke(app, ["map", "--scans", str(tmp_path / "scans"), "-o", str(tmp_path / "o")])
    assert res.exit_code == 0, res.output
    assert "1 failed (frames 2)" in res.output and f"Warning: {GRID_HINT}" in res.output
    lost = [r.getMessage() for r in caplog.records if "failed: tracking fitness" in r.getMessage()]
    assert len(lost) == 1 and "odometry.grid_radius_m (--grid-radius-m)" in lost[0]  # said with the first lost frame
    stage = json.loads((tmp_path / "o" / "stage.json").read_text())
    assert GRID_HINT in stage["warnings"]
    assert "4 of 4 scans: 8 bytes after the last PCD point ignored (first: s0.pcd)" in stage["warnings"]


# the real IMM scans: tests/mapping/test_imm.py


# --------------------------------------------------------------------------- a ROS bag end to end
@pytest.mark.slow
def test_map_bag_cli(tmp_path, npp_scene):
    """`mirrorlidar map --bag`: a PointCloud2 bag written with rosbags from a simulated sequence
    (the fast-turn loop's zig-zag: 0.6 m steps and 45° turns), trajectory APE against the truth."""
    from toolkit.evaluation.trajectory import ape_rmse_interpolated
    from toolkit.io.rosbag import BagWriter
    from toolkit.sim.mapping_dataset import fast_turn_poses, multibeam_scan

    truth_all = fast_turn_poses()
    sel = np.arange(21, 33)  # straight, the zig-zag (±45° per scan), straight again
    truth = Trajectory(truth_all.t[sel] + 50.0, truth_all.poses[sel])
    rng = np.random.default_rng(1)
    bag = tmp_path / "scans.bag"  # ROS1 (tests/io/test_bag_clouds.py reads ROS2 folders too)
    with BagWriter(bag, ros=1) as w:
        for t, T in zip(truth.t, truth.poses, strict=True):
            s = multibeam_scan(npp_scene, T, 10_000, rng)
            w.write_pointcloud2("/points", int(round(t * 1e9)), s, np.full(len(s), 7.0), np.full(len(s), t))
    out = tmp_path / "out"
    res = CliRunner().invoke(app, ["map", "--bag", str(bag), "-o", str(out)])
    assert res.exit_code == 0, res.output
    traj = _read_tum(out / "trajectory_tum.txt")
    np.testing.assert_allclose(traj.t, truth.t, atol=1e-6)  # one pose per message, at its time
    ape = ape_rmse_interpolated(Trajectory(traj.t, traj.poses), truth)
    assert ape <= 0.05  # issue 16's bound for the fast-turn run is 10 cm
    health = json.loads((out / "health.json").read_text())
    assert health["failed"] == [] and len(health["per_frame"]) == len(sel)
    graph = json.loads((out / "graph.json").read_text())
    assert graph["input"]["n_scans"] == len(sel) and str(bag) in graph["input"]["scans"]
    stage = json.loads((out / "stage.json").read_text())
    assert stage["command"][:3] == ["mirrorlidar", "map", "--bag"]


def test_planar_thickness_against_closed_form():
    """Two scans of one plane, 1 cm noise each: aligned, the merged thickness is one scan's noise;
    offset by 4 cm along the normal, it is sqrt(σ² + (d/2)²) (two equal halves d apart)."""
    from toolkit.mapping.scan_map import planar_thickness

    rng = np.random.default_rng(3)

    def scan(dz: float) -> np.ndarray:
        xy = rng.uniform(0.0, 4.0, (40_000, 2))
        return np.c_[xy, 0.5 + dz + rng.normal(0.0, 0.01, len(xy))]

    a = planar_thickness([scan(0.0), scan(0.0)], cell_m=1.0, min_points=20)
    assert a.cells == 16 and a.single_m == pytest.approx(0.01, rel=0.05) and a.ratio == pytest.approx(1.0, abs=0.05)
    b = planar_thickness([scan(0.0), scan(0.04)], cell_m=1.0, min_points=20)
    assert b.merged_m == pytest.approx(np.hypot(0.01, 0.02), rel=0.05) and b.single_m == pytest.approx(0.01, rel=0.05)
    edge = planar_thickness([scan(0.0), rng.uniform(0.0, 4.0, (40_000, 3))])  # a volume: no plane in it
    assert edge.cells == 0 and np.isnan(edge.merged_m)


def _scans_of_a_room(poses: np.ndarray, seed: int = 5):
    """Open3D clouds with normals: the room seen from each pose (sensor frame), 5 mm noise."""
    import open3d as o3d

    from tests.helpers.mapping import room_points

    rng = np.random.default_rng(seed)
    scene = room_points(rng)
    out = []
    for T in poses:
        p = (scene - T[:3, 3]) @ T[:3, :3] + rng.normal(0, 0.005, scene.shape)
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p)).voxel_down_sample(0.1)
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=0.5, max_nn=30))
        out.append(pc)
    return out


def test_pairwise_corrections_and_the_measures_floor():
    """With the true poses the fine ICP applies ~nothing and its loops close; a scan moved by
    0.2 m / 1° shows that correction on both its pairs."""
    from scipy.spatial.transform import Rotation

    from toolkit.mapping.scan_map import pairwise_corrections, triplet_residuals

    poses = np.tile(np.eye(4), (3, 1, 1))
    poses[:, :3, 3] = [[0, 0, 0], [0.5, 0.2, 0], [1.0, -0.1, 0.02]]
    poses[:, :3, :3] = Rotation.from_euler("z", [[0], [3], [-2]], degrees=True).as_matrix()
    clouds = _scans_of_a_room(poses)
    pairs = [(0, 1), (1, 2)]
    c = pairwise_corrections(clouds, poses, pairs)
    assert c.shape == (2, 2) and np.all(c[:, 0] < 0.003) and np.all(c[:, 1] < 0.03)
    r = triplet_residuals(clouds, poses)
    assert r.shape == (1, 2) and r[0, 0] < 0.003 and r[0, 1] < 0.03
    moved = poses.copy()
    moved[1] = poses[1] @ np.r_[np.c_[Rotation.from_euler("z", 1.0, degrees=True).as_matrix(), [0.2, 0, 0]],
                                [[0, 0, 0, 1]]]
    c = pairwise_corrections(clouds, moved, pairs)
    np.testing.assert_allclose(c[:, 1], 1.0, atol=0.05)
    assert np.all(c[:, 0] > 0.15)


def test_no_pairs_no_corrections():
    from toolkit.mapping.scan_map import pairwise_corrections, triplet_residuals

    assert pairwise_corrections([], np.tile(np.eye(4), (2, 1, 1)), []).shape == (0, 2)
    assert triplet_residuals([None, None], np.tile(np.eye(4), (2, 1, 1))).shape == (0, 2)


def test_map_scans_reuses_a_given_odometry_run():
    # the graph from a reused odometry run equals the one that runs its own (graph comparisons
    # in benchmarks/bench_imm_graph.py rely on it); a run of other frames is refused
    from tests.mapping.test_recovery import _box_room
    from toolkit.mapping.recovery import RecoveryOptions
    from toolkit.mapping.scan_map import map_scans

    room = _box_room(np.random.default_rng(5))
    truth = np.stack([np.eye(4)] * 4)
    truth[:, 0, 3] = np.arange(4) * 0.4 - 2.0
    truth[:, 2, 3] = 1.5
    frames = [((room - T[:3, 3]) @ T[:3, :3], 0.1 * k) for k, T in enumerate(truth)]
    opts = RecoveryOptions(global_registration=False)
    own = map_scans(frames, odometry=opts)
    reused = map_scans(frames, odometry=opts, odometry_result=own.odometry)
    np.testing.assert_allclose(reused.trajectory.poses, own.trajectory.poses, atol=1e-9)  # threads: 1e-16 apart
    rel = np.einsum("ij,njk->nik", np.linalg.inv(truth[0]), truth)
    assert np.max(np.linalg.norm(own.trajectory.poses[:, :3, 3] - rel[:, :3, 3], axis=1)) < 0.02
    with pytest.raises(ValueError, match="odometry_result holds 4 frames, not 3"):
        map_scans(frames[:3], odometry=opts, odometry_result=own.odometry)
