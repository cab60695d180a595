"""`mirrorlidar project` on a log made by an independent ray tracer with known mirror parameters."""

import json

import numpy as np
import pytest
from click.testing import CliRunner

from cli.main import app
from toolkit.geometry import mirror
from toolkit.geometry.tait_bryan import pose_from_tait_bryan, rot_x
from toolkit.io.clouds import read_cloud
from toolkit.io.csvlog import write_log
from toolkit.io.tables import read_table

PLANE = mirror.nominal_mirror_plane(np.deg2rad(-20.0))
AXIS = {"py": 0.003, "pz": -0.002, "fi": 0.01, "ka": -0.015}
POSE = [2.0, -1.0, 0.4, 0.02, np.pi / 2, 0.1]


def _ray_traced_log(n=3000, seed=3):
    """Rays → mirror hit → reflected → first wall of a 20 × 14 × 6 m box; returns log + truth (Livox frame)."""
    rng = np.random.default_rng(seed)
    off = np.deg2rad(19.0) * np.sqrt(rng.uniform(0, 1, n))
    az = rng.uniform(0, 2 * np.pi, n)
    b = np.stack([np.cos(off), np.sin(off) * np.cos(az), np.sin(off) * np.sin(az)], axis=1)
    theta = rng.uniform(0, 2 * np.pi, n)
    axis_T = mirror.axis_pose(**AXIS)
    M = np.einsum("ij,njk->nik", axis_T[:3, :3], rot_x(theta))
    n_m = M @ PLANE[:3]
    d_m = PLANE[3] - n_m @ axis_T[:3, 3]
    t_m = -d_m / np.einsum("ij,ij->i", n_m, b)
    hit = t_m[:, None] * b
    r = b - 2 * np.einsum("ij,ij->i", b, n_m)[:, None] * n_m
    lo, hi = np.array([-9.0, -6.0, -2.0]), np.array([11.0, 8.0, 4.0])
    with np.errstate(divide="ignore"):
        s = np.where(r > 0, (hi - hit) / r, (lo - hit) / r)
    s = s.min(axis=1)
    truth = hit + s[:, None] * r
    raw = b * (t_m + s)[:, None]
    log = {"x": raw[:, 0], "y": raw[:, 1], "z": raw[:, 2], "angle": theta,
           "intensity": rng.integers(0, 255, n).astype(float), "t": np.arange(n) * 1e-5}
    return log, truth


def _project(log, calib, out, *options):
    """`mirrorlidar project LOG --calibration CALIB [options] -o OUT` in process."""
    args = ["project", str(log), "--calibration", str(calib), *map(str, options), "-o", str(out)]
    return CliRunner().invoke(app, args)


@pytest.fixture()
def calib_file(tmp_path):
    p = tmp_path / "calib.json"
    p.write_text(json.dumps({"model": "physical", "mirror_plane": PLANE.tolist(), "axis": AXIS,
                             "stations": {"s1": {"pose_tait_bryan": POSE}}}))
    return p


def test_project_returns_true_points_in_order(tmp_path, calib_file):
    log, truth = _ray_traced_log()
    write_log(tmp_path / "log.csv", log)
    out = tmp_path / "out.parquet"
    res = _project(str(tmp_path / "log.csv"), calib_file, str(out))
    assert res.exit_code == 0, res.output
    tab = read_table(out)
    P = np.c_[tab["x"], tab["y"], tab["z"]]
    err = np.linalg.norm(P - truth, axis=1)
    assert len(P) == len(truth)
    assert np.sqrt(np.mean(err**2)) < 1e-4  # limited by the CSV's 1 µm decimals
    np.testing.assert_allclose(tab["intensity"], log["intensity"])


def test_project_with_station_pose_to_ply(tmp_path, calib_file):
    log, truth = _ray_traced_log(500)
    write_log(tmp_path / "log.csv", log)
    out = tmp_path / "world.ply"
    res = _project(str(tmp_path / "log.csv"), calib_file, str(out), "--station", "s1")
    assert res.exit_code == 0, res.output
    T = pose_from_tait_bryan(POSE)
    cloud = read_cloud(out)
    np.testing.assert_allclose(cloud.xyz, truth @ T[:3, :3].T + T[:3, 3], atol=1e-4)


def test_min_range_filter_and_errors(tmp_path, calib_file):
    log, _ = _ray_traced_log(400)
    write_log(tmp_path / "log.csv", log)
    out = tmp_path / "f.parquet"
    r = _project(str(tmp_path / "log.csv"), calib_file, str(out), "--min-range", "8")
    assert r.exit_code == 0
    rng = np.linalg.norm(np.c_[log["x"], log["y"], log["z"]], axis=1)
    assert len(read_table(out)["x"]) == int(np.sum(rng >= 8))
    bad = _project(str(tmp_path / "log.csv"), calib_file, str(tmp_path / "x.ply"), "--station", "nope")
    assert bad.exit_code == 2 and "nope" in bad.output and not (tmp_path / "x.ply").exists()
    bad = _project(str(tmp_path / "missing.csv"), calib_file, str(tmp_path / "x.ply"))
    assert bad.exit_code == 2 and "not found" in bad.output
