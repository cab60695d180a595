"""`mirrorlidar report RUN_DIR` through the click application."""

from __future__ import annotations

from click.testing import CliRunner

from cli.main import app


def test_report_command_writes_html(run_dir, tmp_path):
    out = tmp_path / "out"
    res = CliRunner().invoke(app, ["report", str(run_dir / "evaluation"), "-o", str(out), "--no-pdf"])
    assert res.exit_code == 0, res.output
    assert (out / "report.html").is_file() and (out / "report_manifest.json").is_file()
    assert not (out / "report.pdf").exists()
    assert "planes" in res.output and "not run:" in res.output


def test_report_command_bad_folder_exits_2(tmp_path):
    res = CliRunner().invoke(app, ["report", str(tmp_path / "missing")])
    assert res.exit_code == 2
    assert "no such folder" in res.output
