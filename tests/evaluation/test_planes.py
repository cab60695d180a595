"""Table 1 statistics against an independent SVD plane fit and the simulated truth."""

from __future__ import annotations

import csv
import re

import numpy as np
import pytest

from toolkit.errors import InputError
from toolkit.evaluation.planes import (
    TABLE_COLUMNS,
    PlanarFeature,
    detect_planar_features,
    evaluate_planes,
    features_from_config,
)

SENSOR = np.array([2.0, 3.0, 1.5])


def _patch(rng, origin, u, v, n, size_u, size_v, count, sigma, offset=0.0):
    a = rng.uniform(0, size_u, count)
    b = rng.uniform(0, size_v, count)
    return origin + np.outer(a, u) + np.outer(b, v) + np.outer(offset + sigma * rng.standard_normal(count), n)


def _scene(seed=0):
    """Floor z=0, wall x=6 (close), wall y=30 (far). System offsets along the normal towards the sensor."""
    rng = np.random.default_rng(seed)
    ex, ey, ez = np.eye(3)
    specs = {  # origin, u, v, normal towards sensor, sizes, n_ref, n_sys, offset, sigma_sys
        "floor": (np.array([0.0, 0, 0]), ex, ey, ez, 4, 5, 6000, 5000, 0.026, 0.009),
        "wall": (np.array([6.0, 0, 0]), ey, ez, -ex, 5, 3, 6000, 3000, 0.007, 0.021),
        "far": (np.array([0.0, 30, 0]), ex, ez, -ey, 5, 3, 6000, 300, 0.023, 0.028),
    }
    ref, sys_, truth = [], [], {}
    for name, (o, u, v, n, su, sv, nr, ns, off, sg) in specs.items():
        ref.append(_patch(rng, o, u, v, n, su, sv, nr, 0.002))
        sys_.append(_patch(rng, o, u, v, n, su, sv, ns, sg, off))
        truth[name] = (off, sg, su * sv)
    feats = [
        PlanarFeature("floor", box=np.array([0.5, 0.5, -0.3, 3.5, 4.5, 0.3])),
        PlanarFeature("wall", box=np.array([5.7, 0.5, 0.5, 6.3, 4.5, 2.5])),
        PlanarFeature("far", center=np.array([2.5, 30.0, 1.5]), radius=1.4),
    ]
    return np.vstack(ref), np.vstack(sys_), feats, truth


def _independent(ref_pts, sys_pts, sensor):
    c = ref_pts.mean(axis=0)
    _, _, vt = np.linalg.svd(ref_pts - c, full_matrices=False)
    n = vt[2]
    if n @ (sensor - c) < 0:
        n = -n
    dr = (ref_pts - c) @ n
    ds = (sys_pts - c) @ n
    return dr.mean(), dr.std(), ds.mean(), ds.std()


def test_equals_independent_pca_and_truth():
    ref, sys_, feats, truth = _scene()
    res = evaluate_planes(ref, sys_, feats, sensor=SENSOR)
    assert [f.name for f in res.features] == ["floor", "wall", "far"]
    for feat, fit in zip(feats, res.features, strict=True):
        mr, sr, ms, ss = _independent(ref[feat.contains(ref)], sys_[feat.contains(sys_)], SENSOR)
        assert fit.mu_ref == pytest.approx(mr, abs=1e-6)
        assert abs(fit.mu_ref) < 1e-9  # plane fitted to these points
        assert fit.sigma_ref == pytest.approx(sr, abs=1e-6)
        assert fit.mu_sys == pytest.approx(ms, abs=1e-6)
        assert fit.sigma_sys == pytest.approx(ss, abs=1e-6)
        off, sg, _ = truth[feat.name]
        assert fit.mu_sys == pytest.approx(off, abs=4 * sg / np.sqrt(fit.n_sys))
        assert fit.sigma_sys == pytest.approx(sg, rel=0.15)
        assert fit.sigma_ref == pytest.approx(0.002, rel=0.1)
        assert np.linalg.norm(fit.sys_xyz.mean(0) - SENSOR) == pytest.approx(fit.distance)


def test_normals_towards_sensor_and_fallback():
    ref, sys_, feats, _ = _scene(1)
    res = evaluate_planes(ref, sys_, feats, sensor=SENSOR)
    for fit in res.features:
        assert fit.plane[:3] @ SENSOR + fit.plane[3] > 0
    # Without a sensor: oriented towards the system cloud's centroid; distance unknown.
    res2 = evaluate_planes(ref, sys_, feats)
    c = sys_.mean(axis=0)
    for fit in res2.features:
        assert fit.plane[:3] @ c + fit.plane[3] > 0
        assert np.isnan(fit.distance)
    # The per-feature sensor wins over the global one (a sensor behind the floor flips it).
    feats[0].sensor = np.array([2.0, 3.0, -5.0])
    res3 = evaluate_planes(ref, sys_, feats, sensor=SENSOR)
    assert res3.features[0].plane[2] < 0 and res3.features[0].mu_sys == pytest.approx(-res.features[0].mu_sys)


def test_cumulative_resamples_to_common_density():
    ref, sys_, feats, truth = _scene(2)
    spacing = 0.12
    res = evaluate_planes(ref, sys_, feats, sensor=SENSOR, spacing_m=spacing)
    cum = res.cumulative
    # Each feature keeps about one point per occupied cell: counts follow areas, not densities.
    areas = {"floor": 3 * 4, "wall": 4 * 2, "far": np.pi * 1.4**2}
    # far: 300 points on 15 m^2 ≈ 20/m^2 ≈ one per 0.22 m cell, sparser than the grid: all kept
    raw_far = res.features[2].n_sys
    assert cum["n_sys"] <= sum(f.n_sys for f in res.features)
    expected_close = (areas["floor"] + areas["wall"]) / spacing**2
    n_close = cum["n_sys"] - raw_far
    assert n_close == pytest.approx(expected_close, rel=0.35)
    # Pooled mean ≈ count-weighted truth offsets after resampling.
    w = np.array([areas["floor"] / spacing**2 * 0.8, areas["wall"] / spacing**2 * 0.8, raw_far])
    offs = np.array([truth[k][0] for k in ("floor", "wall", "far")])
    assert cum["mu_sys_m"] == pytest.approx((w * offs).sum() / w.sum(), abs=0.004)
    # Default spacing: the sparsest feature's mean spacing.
    res_d = evaluate_planes(ref, sys_, feats, sensor=SENSOR)
    assert res_d.spacing_sys_m == pytest.approx(np.sqrt(areas["far"] / raw_far), rel=0.2)
    assert abs(res_d.cumulative["mu_ref_m"]) < 1e-3


@pytest.mark.slow
def test_save_writes_table_1(tmp_path):
    ref, sys_, feats, _ = _scene(3)
    res = evaluate_planes(ref, sys_, feats, sensor=SENSOR)
    res.save(tmp_path)
    with open(tmp_path / "table.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert tuple(rows[0].keys()) == TABLE_COLUMNS
    assert [r["feature"] for r in rows] == ["floor", "wall", "far", "cumulative"]
    assert float(rows[1]["mu_sys_m"]) == res.features[1].mu_sys
    assert rows[3]["distance_m"] == ""
    md = (tmp_path / "table.md").read_text()
    assert "| cumulative |" in md and "0.0 mm" in md
    assert r"\begin{tabular}" in (tmp_path / "table.tex").read_text()
    assert "<table" in (tmp_path / "table.html").read_text()
    for name in ("floor", "wall", "far"):
        assert (tmp_path / f"feature_{name}.png").stat().st_size > 1000
        assert (tmp_path / f"feature_{name}.svg").exists()


def test_features_from_config():
    feats, sensor = features_from_config({"sensor": [1, 2, 3], "features": [
        {"name": "A", "box": [0, 0, 0, 1, 1, 1]},
        {"name": "B", "center": [0, 0, 0], "radius": 0.5, "sensor": [0, 0, 9]}]})
    assert sensor.tolist() == [1, 2, 3] and feats[1].sensor.tolist() == [0, 0, 9]
    assert feats[0].contains(np.array([[0.5, 0.5, 0.5], [2, 0, 0]])).tolist() == [True, False]
    assert feats[1].contains(np.array([[0.3, 0.3, 0.0], [0.4, 0.4, 0.0]])).tolist() == [True, False]
    for bad in ({}, {"features": []}, {"features": [{"name": "A"}]},
                {"features": [{"name": "A", "box": [0, 0, 0, 1, 1]}]},
                {"features": [{"name": "A", "box": [1, 0, 0, 0, 1, 1]}]},
                {"features": [{"name": "A", "center": [0, 0, 0], "radius": -1}]},
                {"features": [{"name": "A", "box": [0, 0, 0, 1, 1, 1]}, {"name": "A", "box": [0, 0, 0, 1, 1, 1]}]}):
        with pytest.raises(InputError):
            features_from_config(bad, "f.yaml")


def test_too_few_reference_points():
    ref, sys_, _, _ = _scene(4)
    with pytest.raises(InputError, match="reference points"):
        evaluate_planes(ref, sys_, [PlanarFeature("empty", box=np.array([100, 100, 100, 101, 101, 101.0]))])


def test_automatic_mode_finds_room_planes():
    ref, sys_, _, _ = _scene(5)
    feats = detect_planar_features(ref, distance_threshold=0.01, min_points=200, voxel=0.05)
    assert len(feats) == 3
    res = evaluate_planes(ref, sys_, feats, sensor=SENSOR)
    normals = sorted(tuple(np.round(np.abs(f.plane[:3]), 3)) for f in res.features)
    assert normals == [(0.0, 0.0, 1.0), (0.0, 1.0, 0.0), (1.0, 0.0, 0.0)]
    for f in res.features:
        assert f.sigma_ref < 0.003 and f.n_sys > 100


@pytest.mark.slow
def test_tables_escape_names_flag_few_points_and_explain_cumulative(tmp_path):
    import json

    ref, sys_, feats, _ = _scene(5)
    long = "W" * 300
    feats[0].name = "a&b <img src=x> 50%_#"
    feats[2].name = long
    res = evaluate_planes(ref, sys_, feats, sensor=SENSOR, min_system_points=1000)
    paths = res.save(tmp_path)
    tex = (tmp_path / "table.tex").read_text()
    assert r"a\&b \textless{}img src=x\textgreater{} 50\%\_\#" in tex and "<img" not in tex
    md = (tmp_path / "table.md").read_text()
    assert r"a\&b \<img src=x\> 50%\_\#" in md and not re.search(r"(?<!\\)<img", md)
    assert "&lt;img" in (tmp_path / "table.html").read_text()
    # the far feature's ~100 system points < 1000: flagged (with a star) in every table and in planes.json
    js = json.loads((tmp_path / "planes.json").read_text())
    flags = {r["feature"]: r["few_points"] for r in js["rows"]}
    assert flags == {feats[0].name: False, feats[1].name: False, long: True, "cumulative": False}
    assert js["min_system_points"] == 1000 and "fewer than 1000 system points" in js["note"]
    assert f"| {long} \\* |" in md
    # the note says how the cumulative row was made, with the spacings used
    assert "resampled" in js["note"] and f"{res.spacing_sys_m * 1000:.1f} mm" in js["note"]
    # a 300-character name still gets its figure, under a short unique file name
    fig = paths[f"fig_{long}"]
    assert fig.is_file() and len(fig.name) < 100


def test_min_points_from_config():
    from toolkit.evaluation.planes import MIN_SYSTEM_POINTS, min_points_from_config

    assert min_points_from_config({"features": []}) == MIN_SYSTEM_POINTS
    assert min_points_from_config({"min_system_points": 50}) == 50
    for bad in (-1, 2.5, "x", True):
        with pytest.raises(InputError, match="min_system_points"):
            min_points_from_config({"min_system_points": bad}, "f.yaml")


def test_streamed_selection_from_files_equals_the_in_memory_table(tmp_path, monkeypatch):
    """`evaluate planes` streams the clouds chunk by chunk and keeps only the features' points
    (issue 20): from LAZ files read in 700-point chunks, two system files pooled, the table's
    numbers equal `evaluate_planes` over the whole arrays in memory."""
    import yaml

    import toolkit.io.streaming as streaming
    from toolkit.io.clouds import write_cloud
    from toolkit.stages.planes import PlanesConfig, run_planes

    ref, sys_, feats, _ = _scene(seed=4)
    rng = np.random.default_rng(1)
    ref, sys_ = ref[rng.permutation(len(ref))], sys_[rng.permutation(len(sys_))]  # features spread over chunks
    write_cloud(tmp_path / "ref.laz", ref)
    half = len(sys_) // 2
    write_cloud(tmp_path / "sys_a.laz", sys_[:half])
    write_cloud(tmp_path / "sys_b.laz", sys_[half:])
    (tmp_path / "features.yaml").write_text(yaml.safe_dump({"sensor": SENSOR.tolist(), "features": [
        {"name": "floor", "box": [0.5, 0.5, -0.3, 3.5, 4.5, 0.3]},
        {"name": "wall", "box": [5.7, 0.5, 0.5, 6.3, 4.5, 2.5]},
        {"name": "far", "center": [2.5, 30.0, 1.5], "radius": 1.4}]}))
    monkeypatch.setattr(streaming, "CHUNK_POINTS", 700)
    got = run_planes(PlanesConfig(reference=tmp_path / "ref.laz", clouds=[tmp_path / "sys_a.laz", tmp_path / "sys_b.laz"],
                                  features=tmp_path / "features.yaml")).statistics["rows"]
    from toolkit.io.clouds import read_cloud

    # the in-memory path over the same (LAZ-quantised) points
    R = read_cloud(tmp_path / "ref.laz").xyz
    S = np.vstack([read_cloud(tmp_path / "sys_a.laz").xyz, read_cloud(tmp_path / "sys_b.laz").xyz])
    want = evaluate_planes(R, S, feats, sensor=SENSOR).summary()["rows"]
    assert len(got) == len(want) == 4  # three features and the cumulative row
    for g, w in zip(got, want, strict=True):
        assert g == w
