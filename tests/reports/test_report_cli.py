"""`mirrorlidar report RUN_DIR` through the click application."""

from __future__ import annotations

import pytest
from click.testing import CliRunner

from cli.main import app


@pytest.mark.slow
def test_report_command_writes_html(run_dir, tmp_path):
    out = tmp_path / "out"
    res = CliRunner().invoke(app, ["report", str(run_dir / "evaluation" / "planes"), "-o", str(out), "--no-pdf"])
    assert res.exit_code == 0, res.output
    assert (out / "report.html").is_file() and (out / "report_manifest.json").is_file()
    assert not (out / "report.pdf").exists()
    assert "planes" in res.output and "not run:" in res.output


def test_report_command_bad_folder_exits_2(tmp_path):
    res = CliRunner().invoke(app, ["report", str(tmp_path / "missing")])
    assert res.exit_code == 2
    assert "no such folder" in res.output


@pytest.mark.slow
def test_reproduce_command_on_a_dataset_without_stages(tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    (data / "readme.csv").write_text("nothing here\n")
    out = tmp_path / "out"
    args = ["reproduce", "-o", str(out), "--data", str(data), "--no-pdf", "--quick"]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    assert (out / "report.html").is_file() and (out / "run.json").is_file()
    # only the coverage stage needs no data (it simulates the sensors' patterns)
    assert "not available" in res.output and "sections: coverage\n" in res.output
    # a second run into the same folder replaces the first one's artefacts
    stale = out / "evaluation" / "dem"
    stale.mkdir(parents=True)
    (stale / "dem.json").write_text('{"count": 1}')
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    assert not stale.exists() and "dem.json" not in (out / "report.html").read_text()


@pytest.mark.slow
def test_reproduce_refuses_bad_folders(tmp_path):
    res = CliRunner().invoke(app, ["reproduce", "--data", str(tmp_path / "missing")])
    assert res.exit_code == 2 and "no such folder" in res.output
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "thesis.tex").write_text("keep me")
    res = CliRunner().invoke(app, ["reproduce", "-o", str(busy), "--data", str(tmp_path)])
    assert res.exit_code == 2 and "not empty" in res.output
    assert (busy / "thesis.tex").read_text() == "keep me"
