"""The report built from a run's artefacts: images exist, PDF sections, figures, manifest."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pytest
from pypdf import PdfReader

from reports import html as H
from reports.build import build_report
from reports.figures import image_variance
from reports.manifest import sha256

pytestmark = pytest.mark.slow  # builds the whole report once (~16 s)

TITLES = ("Capture health and timing", "Calibration of the mirror", "Table 1: planar features",
          "Mapping: factor graph", "cloud-to-cloud distances to the VLP-16 map", "DEM comparison and cross sections",
          "Trajectory errors", "Coverage of the field of view", "Manifest")


@pytest.fixture(scope="module")
def built(run_dir):
    return build_report(run_dir)


def _pdf_text(path: Path) -> str:
    return re.sub(r"\s+", " ", "\n".join(p.extract_text() or "" for p in PdfReader(str(path)).pages))


def test_html_references_only_existing_images(built):
    html = built.html.read_text(encoding="utf-8")
    srcs = re.findall(r'<img src="([^"]+)"', html)
    assert len(srcs) >= 15
    for s in srcs:
        assert not s.startswith("/"), f"absolute image path {s}"
        assert (built.html.parent / s).is_file(), s


def test_pdf_contains_every_section_title(built):
    text = _pdf_text(built.pdf)
    for t in TITLES:
        assert t in text, t
    assert len(PdfReader(str(built.pdf)).pages) >= 8


def test_figures_are_not_blank(built):
    figs = [f for s in built.sections for f in s.figures]
    assert len(figs) >= 15
    for f in figs:
        assert image_variance(f) > 1e-3, f


def test_numbers_come_from_the_artefacts(built, run_dir):
    html = built.html.read_text(encoding="utf-8")
    c2c = json.loads((run_dir / "evaluation" / "c2c_livox_vlp16" / "c2c.json").read_text())
    assert f"{c2c['mean'] * 100:.2f} cm" in html
    cal = json.loads((run_dir / "calibration" / "calib_paper.json").read_text())
    assert f"{cal['rms_m'] * 1000:.2f} mm" in html
    # issue 17: how much the encoder harmonics change the residual (physical model's JSON)
    assert "2.10 mm / 3.40 mm" in html and "6.10 mm RMS, 45.90 mm at most" in html
    # the paper's printed Table 1 appears, labelled, beside the run's values
    assert "paper σ_livox" in html and "2.8 cm" in html
    # physical vs paper model comparison uses both files' RMS: 8.5 / 2.1
    assert "4.05" in html
    tr = json.loads((run_dir / "evaluation" / "trajectory_livox" / "trajectory.json").read_text())
    assert H.fmt(tr["ape"]["rmse"]) in html and "trajectory_xy.png" in html
    # the graph: factors by type and the rejected NDT candidate (Fig. 13's missing edge)
    assert "factors: ahrs_prior" in html and "fitness 0.12 &lt; 0.5" in html


def test_manifest_lists_versions_hashes_and_sections(built, run_dir):
    m = json.loads(built.manifest.read_text())
    for pkg in ("python", "numpy", "open3d", "weasyprint", "mirrorlidar"):
        assert m["versions"][pkg] and m["versions"][pkg] != "not installed"
    arts = {a["path"]: a for a in m["artefacts"]}
    assert arts["evaluation/dem/dem.json"]["sha256"] == sha256(run_dir / "evaluation" / "dem" / "dem.json")
    assert "calibration/calib_physical.json" in arts
    assert [i["path"] for i in m["inputs"]] == ["data/truth_tum.txt"]
    assert {s["id"] for s in m["sections"]} == {"sync", "calibration", "planes", "mapping", "maps", "dem",
                                                "trajectory", "coverage"}
    assert m["not_run"] == []
    assert m["timings_s"]["simulate"] == 1.0 and m["timings_s"]["report"] > 0


def test_missing_and_malformed_artefacts_are_listed_not_faked(run_dir, tmp_path):
    part = tmp_path / "part"
    shutil.copytree(run_dir / "evaluation" / "planes", part / "planes")
    (part / "dem").mkdir()
    (part / "dem" / "dem.json").write_text("{not json")
    res = build_report(part, pdf=False)
    assert [s.id for s in res.sections] == ["planes"]
    reasons = {n["id"]: n["reason"] for n in res.not_run}
    assert reasons["calibration"] == "no artefacts found"
    assert reasons["dem"].startswith("failed: JSONDecodeError")
    html = res.html.read_text(encoding="utf-8")
    assert "DEM comparison and cross sections" in html  # listed under "Not run"
    assert 'id="dem"' not in html and 'id="calibration"' not in html
