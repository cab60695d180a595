"""The reproduce driver: steps are stage calls, statuses recorded, a failure is reported, report built."""

from __future__ import annotations

import json

import numpy as np
import pytest

from reports.reproduce import Run, Skip, Stage, failures, reproduce, stage_c2c
from toolkit.io.clouds import write_cloud


def _planes_stage(run: Run) -> str:
    from toolkit.evaluation.planes import PlanarFeature, evaluate_planes

    rng = np.random.default_rng(0)
    ref = np.column_stack([rng.uniform(0, 2, 4000), rng.uniform(0, 2, 4000), rng.normal(0, 0.002, 4000)])
    sys_ = np.column_stack([rng.uniform(0, 2, 900), rng.uniform(0, 2, 900), 0.01 + rng.normal(0, 0.02, 900)])
    feats = [PlanarFeature("A", box=np.array([0, 0, -1, 1, 1, 1.0])),
             PlanarFeature("B", box=np.array([1, 1, -1, 2, 2, 1.0]))]
    evaluate_planes(ref, sys_, feats, sensor=np.array([1, 1, 5.0])).save(run.dir("evaluation", "planes"))
    return "planes ok"


def _skip_stage(run: Run) -> str:
    return str(run.first("no_such_input.tif", "a DEM"))


def _failing_stage(run: Run) -> str:
    raise RuntimeError("boom")


@pytest.mark.slow
def test_reproduce_records_every_stage_and_builds_the_report(tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    (data / "notes.csv").write_text("x\n1\n")
    stages = [Stage("planes", ("planes",), _planes_stage), Stage("dem", ("dem",), _skip_stage),
              Stage("mapping", ("mapping",), _failing_stage)]
    seen = []
    run_log, report = reproduce(tmp_path / "out", data=data, pdf=False, stages=stages, on_stage=seen.append)
    assert [e["name"] for e in seen] == ["planes", "dem", "mapping"]
    status = {e["name"]: (e["status"], e["message"]) for e in run_log["stages"]}
    assert status["planes"] == ("ok", "planes ok")
    assert status["dem"][0] == "not available" and "no_such_input.tif" in status["dem"][1]
    assert status["mapping"] == ("failed", "RuntimeError: boom")
    assert [e["name"] for e in failures(run_log)] == ["mapping"]
    saved = json.loads((tmp_path / "out" / "run.json").read_text())
    assert saved["total_seconds"] >= saved["stages_seconds"] > 0
    assert [s.id for s in report.sections] == ["planes"]
    reasons = {n["id"]: n["reason"] for n in report.not_run}
    assert "not available" in reasons["dem"] and "RuntimeError: boom" in reasons["mapping"]
    assert (tmp_path / "out" / "evaluation" / "planes" / "table.csv").is_file()  # written before the failure
    assert reasons["sync"] == "no artefacts found"
    html = report.html.read_text(encoding="utf-8")
    assert "feature_A.png" in html and "paper μ_livox" in html


@pytest.mark.slow
def test_c2c_stage_on_two_maps(tmp_path):
    rng = np.random.default_rng(2)
    ref = rng.uniform(0, 10, (20000, 3))
    ref[:, 2] = 0.0
    cmp_ = ref[:5000] + np.array([0, 0, 0.03])
    write_cloud(tmp_path / "livox.ply", cmp_)
    write_cloud(tmp_path / "vlp.ply", ref)
    run = Run(out=tmp_path / "out", data=None)
    with pytest.raises(Skip):
        stage_c2c(run)
    run.products.update(map_livox=tmp_path / "livox.ply", map_vlp16=tmp_path / "vlp.ply")
    msg = stage_c2c(run)
    assert "5,000 points" in msg
    s = json.loads((tmp_path / "out" / "evaluation" / "c2c_livox_vlp16" / "c2c.json").read_text())
    assert s["mean"] == pytest.approx(0.03, abs=1e-6)
    from reports.build import build_report

    rep = build_report(tmp_path / "out", pdf=False, max_render_points=5000)
    assert [x.id for x in rep.sections] == ["maps"]
    html = rep.html.read_text(encoding="utf-8")
    assert "3.00 cm" in html and "c2c_render_0.png" in html


@pytest.mark.slow
@pytest.mark.parametrize("has_mapping", [True, False])
def test_mapping_supplement_only_without_a_bundled_mapping_part(tmp_path, monkeypatch, has_mapping):
    """The default data (sample_data/) with mapping/map.yaml is mapped as is; without, a short run is simulated."""
    import reports.reproduce as rp

    data = tmp_path / "sample_data"
    (data / "mapping").mkdir(parents=True)
    (data / "notes.csv").write_text("x\n1\n")
    if has_mapping:
        (data / "mapping" / "map.yaml").write_text("lidar: {kind: mirror}\n")
    simulated = []
    monkeypatch.setattr(rp, "resolve_data", lambda data, simulate: tmp_path / "sample_data")
    monkeypatch.setattr(rp, "supplement_mapping", lambda run: simulated.append(run.data) or "simulated")
    stages = [Stage("mapping", ("mapping",), lambda run: f"{len(run.find('map.yaml'))} configs")]
    run_log, _ = reproduce(tmp_path / "out", pdf=False, stages=stages)
    names = [e["name"] for e in run_log["stages"]]
    assert names == (["mapping"] if has_mapping else ["simulate-mapping", "mapping"])
    assert simulated == ([] if has_mapping else [data])


def test_bundled_sample_has_a_mapping_part_for_reproduce():
    """sample_data/ (what `make reproduce` uses) carries the mapping run, so nothing is simulated."""
    from pathlib import Path

    from reports.reproduce import REPO_ROOT

    root = Path(REPO_ROOT) / "sample_data"
    if not (root / "manifest.json").is_file():
        pytest.skip("sample_data/ has not been generated")
    run = Run(out=root, data=root)
    found = run.find("map.yaml")
    assert [p.relative_to(root).as_posix() for p in found] == ["mapping/map.yaml"]
    assert (found[0].parent / "map_vlp16.yaml").is_file() and (found[0].parent / "truth_tum.txt").is_file()
