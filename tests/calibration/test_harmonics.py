"""Issue 17: the encoder harmonic model θ = r + Σ_k (a_k cos k·r + b_k sin k·r) — its Jacobians
in the solver, the calibration file (old files load, harmonics applied) and `project` using it."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
from click.testing import CliRunner

from cli.main import app
from toolkit.calibration.linearise import Pairs, linearise
from toolkit.calibration.parameters import MirrorParams
from toolkit.geometry.mirror import axis_pose, nominal_mirror_plane, project
from toolkit.geometry.tait_bryan import pose_from_tait_bryan
from toolkit.io.calibration_file import load_calibration
from toolkit.io.csvlog import write_log

HARM = np.radians([0.05, 0.03, 0.01, -0.02])
AXIS = [0.002, -0.001, 0.004, -0.003]


def _pairs(n: int = 60, seed: int = 0) -> Pairs:
    rng = np.random.default_rng(seed)
    b = np.column_stack([np.ones(n), rng.uniform(-0.3, 0.3, (n, 2))])
    raw = b / np.linalg.norm(b, axis=1, keepdims=True) * rng.uniform(3, 30, (n, 1))
    normal = rng.normal(size=(n, 3))
    return Pairs(raw, rng.uniform(0, 2 * np.pi, n), rng.normal(size=(n, 3)),
                 normal / np.linalg.norm(normal, axis=1, keepdims=True))


def test_harmonic_jacobian_columns_match_finite_differences():
    pairs = _pairs()
    T = pose_from_tait_bryan([1.0, 2.0, 0.5, 0.02, -1.55, 0.4])
    params = MirrorParams(nominal_mirror_plane(0.9), AXIS, HARM)
    blocks = linearise(pairs, params, T, "physical", "none", 1.0)

    def r(p: MirrorParams) -> np.ndarray:
        W = p.project(pairs.raw, pairs.theta, "physical") @ T[:3, :3].T + T[:3, 3]
        return np.einsum("ij,ij->i", W - pairs.target, pairs.normal)

    h = 1e-7
    J = np.empty((len(pairs.raw), params.n_reduced))
    for k in range(params.n_reduced):
        d = np.zeros(params.n_reduced)
        d[k] = h
        J[:, k] = (r(params.retract(d)) - r(params.retract(-d))) / (2 * h)
    np.testing.assert_allclose(blocks.H_cc, J.T @ J, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(blocks.g_c, J.T @ r(params), rtol=1e-5, atol=1e-6)
    assert params.names()[-4:] == ("a1", "b1", "a2", "b2") and blocks.H_cc.shape == (11, 11)


def _calibration(path, harmonics=None) -> None:
    data = {"model": "physical", "mirror_plane": list(nominal_mirror_plane(0.9)),
            "axis": dict(zip(("py", "pz", "fi", "ka"), AXIS, strict=True))}
    if harmonics is not None:
        data["encoder_harmonics"] = [float(v) for v in harmonics]
    path.write_text(json.dumps(data))


def test_old_files_load_without_harmonics_and_new_ones_apply_them(tmp_path):
    _calibration(tmp_path / "old.json")
    _calibration(tmp_path / "new.json", HARM)
    old, new = load_calibration(tmp_path / "old.json"), load_calibration(tmp_path / "new.json")
    assert old.encoder_harmonics == [] and len(new.encoder_harmonics) == 4
    p = _pairs(200, seed=3)
    plane, axT = np.asarray(old.mirror_plane), axis_pose(*AXIS)
    np.testing.assert_array_equal(old.project(p.raw, p.theta), project(p.raw, p.theta, plane, axT))
    r = p.theta
    theta = r + HARM[0] * np.cos(r) + HARM[1] * np.sin(r) + HARM[2] * np.cos(2 * r) + HARM[3] * np.sin(2 * r)
    np.testing.assert_allclose(new.project(p.raw, p.theta), project(p.raw, theta, plane, axT), atol=1e-12)
    # 0.05° at 30 m is ~5 cm of the points: the harmonics are not a rounding matter
    assert np.max(np.linalg.norm(new.project(p.raw, p.theta) - old.project(p.raw, p.theta), axis=1)) > 0.01
    (tmp_path / "odd.json").write_text(json.dumps(json.loads((tmp_path / "new.json").read_text())
                                                  | {"encoder_harmonics": [0.1]}))
    result = CliRunner().invoke(app, ["project", str(tmp_path / "log.csv"), "--calibration",
                                      str(tmp_path / "odd.json"), "-o", str(tmp_path / "x.csv")])
    # exit 2 alone would also be the missing log: the message must name the field
    assert result.exit_code == 2 and "field encoder_harmonics" in result.output and "pairs" in result.output


def test_project_command_applies_the_harmonics(tmp_path):
    p = _pairs(500, seed=5)
    write_log(tmp_path / "log.csv", {"x": p.raw[:, 0], "y": p.raw[:, 1], "z": p.raw[:, 2], "angle": p.theta,
                                     "intensity": np.zeros(len(p.theta)), "t": np.arange(len(p.theta)) * 1e-5})
    _calibration(tmp_path / "old.json")
    _calibration(tmp_path / "new.json", HARM)
    out = {}
    for name in ("old", "new"):
        res = CliRunner().invoke(app, ["project", str(tmp_path / "log.csv"), "--calibration",
                                       str(tmp_path / f"{name}.json"), "-o", str(tmp_path / f"{name}.parquet")])
        assert res.exit_code == 0, res.output
        df = pd.read_parquet(tmp_path / f"{name}.parquet")
        out[name] = df[["x", "y", "z"]].to_numpy()
    plane, axT = nominal_mirror_plane(0.9), axis_pose(*AXIS)
    r = p.theta
    theta = r + HARM[0] * np.cos(r) + HARM[1] * np.sin(r) + HARM[2] * np.cos(2 * r) + HARM[3] * np.sin(2 * r)
    np.testing.assert_allclose(out["new"], project(p.raw, theta, plane, axT), atol=2e-6)
    np.testing.assert_allclose(out["old"], project(p.raw, p.theta, plane, axT), atol=2e-6)
