"""The map streamed submap by submap into PLY/LAZ (issue 16): the same points and fields as the map
computed whole in memory, in memory that does not grow with the number of submaps; the `map`
command's phase lines when stderr is not a terminal."""

from __future__ import annotations

import json
import tracemalloc
from pathlib import Path

import laspy
import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from toolkit.geometry.se3 import make_pose
from toolkit.io.clouds import read_cloud
from toolkit.mapping.pipeline import MappingResult, iter_map_chunks, map_points
from toolkit.mapping.submaps import StoredSubmap, Submap
from toolkit.stages.map import MAP_LAZ, MAP_PLY, write_map

SAMPLE = Path(__file__).resolve().parents[2] / "sample_data" / "mapping"


def _submaps(n: int, per: int = 2000, seed: int = 0, store: Path | None = None, intensity: bool = True):
    """`n` submaps 1.5 m apart along a gentle curve, points within 20 m, times in each node's span."""
    rng = np.random.default_rng(seed)
    subs, node_t = [], 10.0 + 1.5 * np.arange(n)
    for k in range(n):
        pose = make_pose(Rotation.from_euler("z", 0.05 * k).as_matrix(), [1.5 * k, 0.1 * k**1.5, 0.0])
        pts = rng.uniform(-20.0, 20.0, (per, 3)).astype(np.float32)
        tt = np.sort(rng.uniform(node_t[k], node_t[k] + 1.5, per))
        if store is not None:
            subs.append(StoredSubmap.save(store, k, float(node_t[k]), pose, pts, tt))
        else:
            subs.append(Submap(k, float(node_t[k]), pose, pts, tt, rng.uniform(0, 255, per) if intensity else None))
    return subs


def _result(subs, seed: int = 1) -> MappingResult:
    """A graph 'solution': every node moved by a different small rigid correction."""
    rng = np.random.default_rng(seed)
    initial = np.stack([s.pose for s in subs])
    corr = np.stack([make_pose(Rotation.from_rotvec(rng.normal(0, 0.01, 3)).as_matrix(), rng.normal(0, 0.05, 3))
                     for _ in subs])
    return MappingResult(np.array([s.t0 for s in subs]), initial, corr @ initial, [], None, {})  # type: ignore[arg-type]


def _first_per_voxel(p: np.ndarray, voxel: float) -> np.ndarray:
    """Independent of the toolkit's: a dict of the first point index per voxel key."""
    seen: dict[tuple, int] = {}
    for i, key in enumerate(map(tuple, np.floor(p / voxel).astype(np.int64))):
        seen.setdefault(key, i)
    return np.array(sorted(seen.values()), dtype=np.int64)


def _expected(subs, res: MappingResult, voxel: float):
    """The map computed here: each point moved by the node correction SLERP/linearly interpolated
    at its own time (SciPy's Slerp, np.interp), clamped to the nodes' span."""
    corr = res.poses @ np.linalg.inv(res.initial_poses)
    slerp = Slerp(res.node_t, Rotation.from_matrix(corr[:, :3, :3]))
    xyz, ids, ts, inten = [], [], [], []
    for s in subs:
        pts, tt = s.points.astype(np.float64), s.times
        keep = _first_per_voxel(pts, voxel) if voxel > 0 else np.arange(len(pts))
        pts, tt = pts[keep], tt[keep]
        T = res.initial_poses[s.id]
        w0 = pts @ T[:3, :3].T + T[:3, 3]
        tc = np.clip(tt, res.node_t[0], res.node_t[-1])
        trans = np.column_stack([np.interp(tc, res.node_t, corr[:, i, 3]) for i in range(3)])
        xyz.append(slerp(tc).apply(w0) + trans)
        ids.append(np.full(len(tt), s.id))
        ts.append(tt)
        if s.intensity is not None:
            inten.append(np.asarray(s.intensity)[keep])
    return np.concatenate(xyz), np.concatenate(ids), np.concatenate(ts), (np.concatenate(inten) if inten else None)


@pytest.mark.parametrize("voxel", [0.0, 0.5])
def test_streamed_map_equals_the_map_in_memory(tmp_path, voxel):
    subs = _submaps(7)
    res = _result(subs)
    n = write_map(tmp_path, (MAP_PLY, MAP_LAZ), subs, res, voxel, node_field="node_id",
                  node_scan=np.arange(len(subs)) * 3)
    xyz, ids, tt, inten = _expected(subs, res, voxel)
    assert n == len(xyz) and (voxel > 0 or n == 7 * 2000) and (voxel == 0 or n < 7 * 2000)
    ply = read_cloud(tmp_path / MAP_PLY)
    np.testing.assert_allclose(ply.xyz, xyz, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(ply.fields["node_id"], ids)
    np.testing.assert_array_equal(ply.fields["scan"], ids * 3)
    np.testing.assert_array_equal(ply.fields["t"], tt)
    np.testing.assert_array_equal(ply.fields["intensity"], inten)
    # the toolkit's whole-map function (what the stage held before) gives the same points
    m_xyz, m_ids, m_t = map_points(subs, res, voxel)
    np.testing.assert_array_equal(ply.xyz, m_xyz)
    np.testing.assert_array_equal(ply.fields["node_id"], m_ids)
    np.testing.assert_array_equal(ply.fields["t"], m_t)
    laz = read_cloud(tmp_path / MAP_LAZ)
    assert np.abs(laz.xyz - xyz).max() <= 0.5e-4 + 1e-9  # LAS steps of 1e-4 m
    for k in ("node_id", "scan", "t", "intensity"):
        np.testing.assert_array_equal(laz.fields[k], ply.fields[k])
    raw = laspy.read(tmp_path / MAP_LAZ)
    assert raw.header.point_count == n
    np.testing.assert_array_equal(np.asarray(raw.gps_time), tt)


def test_stored_submaps_stream_and_no_output_counts_only(tmp_path):
    store = tmp_path / "store"
    store.mkdir()
    subs = _submaps(5, store=store)
    res = _result(subs)
    out = tmp_path / "out"
    out.mkdir()
    n = write_map(out, (MAP_PLY,), subs, res, 0.3)
    xyz, ids, tt, inten = _expected(subs, res, 0.3)
    assert inten is None and n == len(xyz)
    ply = read_cloud(out / MAP_PLY)
    assert set(ply.fields) == {"submap_id", "t"}  # stored submaps carry no intensity
    np.testing.assert_allclose(ply.xyz, xyz, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(ply.fields["submap_id"], ids)
    assert write_map(None, (MAP_PLY,), subs, res, 0.3) == n  # no output folder: counted, nothing written
    assert sorted(p.name for p in out.iterdir()) == [MAP_PLY]


def _peak_bytes(tmp_path: Path, n: int) -> int:
    store = tmp_path / f"s{n}"
    store.mkdir()
    subs = _submaps(n, per=10_000, store=store)
    res = _result(subs)
    out = tmp_path / f"o{n}"
    out.mkdir()
    tracemalloc.start()
    try:
        write_map(out, (MAP_PLY, MAP_LAZ), subs, res, 0.0)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert len(read_cloud(out / MAP_PLY)) == 10_000 * n
    return peak


def test_map_write_memory_does_not_grow_with_the_number_of_submaps(tmp_path):
    short, long = _peak_bytes(tmp_path, 4), _peak_bytes(tmp_path, 32)
    assert long < 1.3 * short, (short, long)
    whole = 32 * 10_000 * 36  # the map held whole: xyz float64, id, t
    assert long < whole / 3, (long, whole)


@pytest.mark.slow
def test_map_command_streams_the_map_and_logs_its_phases(tmp_path, monkeypatch):
    """`mirrorlidar map` on the sample run: map.ply and map.las equal the same run's map computed
    whole in memory; with stderr not a terminal (CliRunner), one line per phase."""
    if not (SAMPLE / "map.yaml").is_file():
        pytest.skip("sample_data/ has not been generated")
    from click.testing import CliRunner

    import toolkit.stages.map as map_stage
    from cli.main import app

    text = (SAMPLE / "map.yaml").read_text().replace("las: false", "las: true")
    for name in ("points.parquet", "calibration.json", "odometry_filtered.csv", "odometry.bag"):
        text = text.replace(f" {name}", f" {SAMPLE / name}")
    cfg = tmp_path / "map.yaml"
    cfg.write_text(text)
    in_memory = {}
    streamed = map_stage.write_map

    def spy(out, names, submaps, result, voxel_m, **kw):
        in_memory["map"] = map_points(submaps, result, voxel_m)
        in_memory["intensity"] = np.concatenate([c.intensity for c in iter_map_chunks(submaps, result, voxel_m)])
        return streamed(out, names, submaps, result, voxel_m, **kw)

    monkeypatch.setattr(map_stage, "write_map", spy)
    res = CliRunner().invoke(app, ["map", str(cfg), "-o", str(tmp_path / "out")])
    assert res.exit_code == 0, res.output
    out = tmp_path / "out"
    xyz, ids, tt = in_memory["map"]
    ply = read_cloud(out / "map.ply")
    np.testing.assert_allclose(ply.xyz, xyz, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(ply.fields["submap_id"], ids)
    np.testing.assert_array_equal(ply.fields["t"], tt)
    # the point table's intensity (float32) follows every point through submaps and store
    assert ply.fields["intensity"].dtype == np.float32 and len(ply.fields["intensity"]) == len(xyz)
    np.testing.assert_array_equal(ply.fields["intensity"], in_memory["intensity"])
    las = read_cloud(out / "map.las")
    assert np.abs(las.xyz - xyz).max() <= 0.5e-4 + 1e-9
    np.testing.assert_array_equal(las.fields["submap_id"], ids)
    np.testing.assert_array_equal(las.fields["intensity"], ply.fields["intensity"])
    stage = json.loads((out / "stage.json").read_text())
    graph = json.loads((out / "graph.json").read_text())
    assert stage["statistics"]["map_points"] == graph["input"]["map_points"] == len(xyz)
    assert sorted(stage["outputs"]) == ["graph.json", "map.las", "map.ply", "trajectory_tum.txt"]
    # the result loads back without holding the map, which it reads on demand
    loaded = map_stage.MapResult.load(out)
    assert not loaded.is_empty() and loaded.map_names == ("map.ply", "map.las")
    np.testing.assert_array_equal(loaded.read_map().xyz, ply.xyz)
    files = loaded.save(tmp_path / "copy")  # saved elsewhere: the map files are copied
    assert sorted(f.name for f in files) == ["graph.json", "map.las", "map.ply", "trajectory_tum.txt"]
    assert (tmp_path / "copy" / "map.las").read_bytes() == (out / "map.las").read_bytes()
    np.testing.assert_array_equal(read_cloud(tmp_path / "copy" / "map.ply").xyz, ply.xyz)
    # one line per phase, with counts and seconds
    lines = [ln for ln in res.stderr.splitlines() if ln.startswith("map: ")]
    heads = [ln.split(":")[1].strip() for ln in lines]
    assert heads[:3] == ["unwarp", "submaps", "NDT consecutive"] and heads[-1] == "map write", lines
    assert "graph (first)" in heads and "graph (final)" in heads and "NDT loop" in heads
    nodes = len(graph["nodes"])
    assert lines[1].startswith(f"map: submaps: {nodes} submaps of ") and f"{stage['statistics']['points_used']} read" in lines[1]
    assert lines[-1].startswith(f"map: map write: {len(xyz)} points of {nodes} submaps into map.ply, map.las in ")
    matches = graph["ndt"]["accepted"] + graph["ndt"]["rejected"]
    for kind in ("consecutive", "loop"):
        n_pairs = sum(m["kind"] == kind for m in matches)
        assert f"map: NDT {kind}: {n_pairs} pair{'' if n_pairs == 1 else 's'} in " in res.stderr
    for ln in lines:  # every line ends with its seconds
        assert ln.endswith(" s") and float(ln.rsplit(" in ", 1)[-1][:-2]) >= 0.0, ln
