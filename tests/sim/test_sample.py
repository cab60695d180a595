"""`simulate sample`: deterministic (same seed → same bytes) and complete."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from cli.main import app
from toolkit.sim.dataset import sha256
from toolkit.sim.sample import simulate_sample

REPO = Path(__file__).resolve().parents[2]


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    a, b = tmp_path_factory.mktemp("a"), tmp_path_factory.mktemp("b")
    simulate_sample(a, seed=0)
    res = CliRunner().invoke(app, ["simulate", "sample", "--out", str(b)])
    assert res.exit_code == 0, res.output
    return a, b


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
                 "calibration/exact/station1.csv", "dem/dem.tif", "dem/als.laz", "manifest.json"):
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
