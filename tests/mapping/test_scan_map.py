"""`mirrorlidar map --scans DIR` end to end on a simulated scan folder, and the IMM real scans
(issue 16): checked odometry + GICP + factor graph, outputs as DESIGN.md §4 promises."""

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


# --------------------------------------------------------------------------- the real IMM scans
IMM_SCANS = 14
@pytest.fixture(scope="module")
def imm(realdata):
    d = realdata / "imm"
    if not (d / "data_processed").is_dir():
        pytest.skip(f"{d} not available")
    from toolkit.io.poses import read_initial_poses
    from toolkit.io.scans import ScanFolder

    folder = ScanFolder(d / "data_processed")
    priors = read_initial_poses(d / "model_processed_pointXYZIRNL.xml", len(folder),
                                names=[f.name for f in folder.files])
    # every second point keeps the test time modest; the first 14 scans end before the 20.5 m
    # step from scan 13 to 14, where the checked odometry still fails (issue 16, not yet met)
    frames = [(p[::2], t) for p, t in (folder[k] for k in range(IMM_SCANS))]
    return frames, priors[:IMM_SCANS]


def _clouds(frames):
    import open3d as o3d

    out = []
    for p, _ in frames:
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p)).voxel_down_sample(0.1)
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=0.5, max_nn=30))
        out.append(pc)
    return out


@pytest.mark.slow
def test_imm_rough_poses_as_priors_make_a_consistent_map(imm):
    from toolkit.mapping.recovery import RecoveryOptions
    from toolkit.mapping.scan_map import map_scans, pairwise_corrections

    frames, priors = imm
    clouds = _clouds(frames)
    pairs = [(i, i + 1) for i in range(len(frames) - 1)]
    before = np.median(pairwise_corrections(clouds, priors, pairs), axis=0)
    assert before[0] > 0.2 and before[1] > 1.0  # rough poses: 0.29 m / 2.4° here (0.39 m / 2.2° over all 66)
    res = map_scans(frames, priors=priors, odometry=RecoveryOptions(voxel_m=0.5, max_range_m=80.0))
    assert res.odometry.failed == []
    after = np.median(pairwise_corrections(clouds, res.trajectory.poses, pairs), axis=0)
    assert after[0] <= 0.02 and after[1] <= 0.1  # issue 16: <= 2 cm / 0.1°
