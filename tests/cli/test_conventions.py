"""One rule for every command (issue 15 item 9, issue 18): -o/--output, --config FILE with flags
on top, help on every option, range-checked numbers as one-line errors, deprecated spellings."""

from __future__ import annotations

import json

import click
import numpy as np
import pytest
from click.testing import CliRunner

from cli.main import app
from reports.reproduce import REPO_ROOT

SAMPLE = REPO_ROOT / "sample_data"
STAGE_COMMANDS = (("sync",), ("project",), ("calibrate",), ("map",), ("evaluate", "planes"), ("evaluate", "c2c"),
                  ("evaluate", "dem"), ("evaluate", "trajectory"), ("evaluate", "coverage"))


def _commands(group: click.Group, prefix=()):
    ctx = click.Context(group)
    for name in group.list_commands(ctx):  # commands are loaded lazily (cli/main.py)
        cmd = group.get_command(ctx, name)
        if isinstance(cmd, click.Group):
            yield from _commands(cmd, prefix + (name,))
        else:
            yield prefix + (name,), cmd


def test_every_option_has_help_text():
    missing = [f"{' '.join(path)} {opt.opts[0]}" for path, cmd in _commands(app) for opt in cmd.params
               if isinstance(opt, click.Option) and not opt.hidden and not (opt.help or "").strip()]
    assert not missing, missing


@pytest.mark.parametrize("path", STAGE_COMMANDS)
def test_stage_commands_share_output_config_and_allow_empty(path):
    cmd = dict(_commands(app))[path]
    opts = {o for p in cmd.params if isinstance(p, click.Option) for o in p.opts}
    assert {"-o", "--output", "--config", "--allow-empty", "--out"} <= opts
    hidden = {o for p in cmd.params if isinstance(p, click.Option) and p.hidden for o in p.opts}
    assert "--out" in hidden


def _err(args):
    res = CliRunner().invoke(app, [str(a) for a in args])
    lines = [ln for ln in res.output.splitlines() if ln.strip() and not ln.startswith("Warning:")]
    return res.exit_code, lines


@pytest.mark.parametrize("option, value, shown", [
    ("--counts-per-rev", "0", "--counts-per-rev"), ("--encoder-rate-hz", "0", "--encoder-rate-hz"),
    ("--encoder-rate-hz", "nan", "--encoder-rate-hz"), ("--max-gap-ms", "-1", "--max-gap-ms"),
    ("--smooth-window", "-3", "--smooth-window"), ("--livox-port", "0", "--livox-port"),
    ("--livox-port", "70000", "--livox-port"), ("--lvx-start-s", "nan", "--lvx-start-s")])
def test_sync_options_are_range_checked(tmp_path, option, value, shown):
    cap = tmp_path / "c.pcap"
    cap.write_bytes(b"\xd4\xc3\xb2\xa1" + bytes(20))
    code, lines = _err(["sync", cap, option, value, "-o", tmp_path / "p.parquet"])
    assert code == 2 and len(lines) == 1 and lines[0].startswith("Error:") and shown in lines[0], lines
    assert list(tmp_path.iterdir()) == [cap]


@pytest.mark.parametrize("args, shown", [
    (["evaluate", "c2c", "A", "B", "--max-distance-m", "nan"], "--max-distance-m"),
    (["evaluate", "c2c", "A", "B", "-k", "2"], "--neighbours"),
    (["evaluate", "dem", "A", "B", "--corridor-m", "0"], "--corridor-m"),
    (["evaluate", "dem", "A", "B", "--polyline", "1,1;1,1"], "same point"),
    (["evaluate", "dem", "A", "B", "--polyline", "nan,1;2,2"], "finite"),
    (["evaluate", "coverage", "--simulate-seconds", "1", "--resolution-deg", "0"], "--resolution-deg"),
    (["evaluate", "trajectory", "A", "B", "--max-diff-s", "-1"], "--max-diff-s"),
    (["evaluate", "trajectory", "A", "B", "-d", "inf"], "--delta"),
    (["evaluate", "planes", "--reference", "A", "--cloud", "B", "--spacing-m", "-1", "--auto"], "--spacing-m"),
    (["project", "A", "--calibration", "B", "--pose", "0,0,0,0,nan,0"], "--pose"),
    (["project", "A", "--calibration", "B", "--min-range-m", "-1"], "--min-range-m"),
])
def test_numbers_are_checked_where_they_enter(tmp_path, args, shown):
    code, lines = _err([*args, "-o", tmp_path / "out"])
    assert code == 2 and len(lines) == 1 and lines[0].startswith("Error:") and shown in lines[0], lines


@pytest.mark.slow
def test_deprecated_spellings_still_work_with_a_note(tmp_path):
    res = CliRunner().invoke(app, ["evaluate", "coverage", "--simulate", "0.05", "--resolution", "2",
                                   "--out", str(tmp_path / "cov")])
    assert res.exit_code == 0, res.output
    notes = [ln for ln in res.output.splitlines() if ln.startswith("Warning:") and "deprecated" in ln]
    assert len(notes) == 3
    cfg = json.loads((tmp_path / "cov" / "stage.json").read_text())["config"]
    assert cfg["simulate_seconds"] == 0.05 and cfg["resolution_deg"] == 2.0


@pytest.mark.slow
def test_config_file_with_flags_on_top(tmp_path):
    (tmp_path / "cov.yaml").write_text("simulate_seconds: 0.05\nresolution_deg: 3\nrpm: 50\noutput: out\n")
    res = CliRunner().invoke(app, ["evaluate", "coverage", "--config", str(tmp_path / "cov.yaml"),
                                   "--resolution-deg", "2"])
    assert res.exit_code == 0, res.output
    rec = json.loads((tmp_path / "out" / "stage.json").read_text())  # output relative to the YAML
    assert rec["config"]["resolution_deg"] == 2.0 and rec["config"]["rpm"] == 50.0
    assert rec["command"][rec["command"].index("--resolution-deg") + 1] == "2.0"


@pytest.mark.parametrize("text, shown", [
    ("simulate_seconds: [1, 2\nrpm: 3\n", "line 2"),
    ("simulate_seconds: 1\nresolution_deg: -1\n", "resolution_deg"),
    ("simulate_seconds: 1\nnot_a_field: 2\n", "not_a_field"),
])
def test_config_file_errors_name_the_file_and_the_line_or_field(tmp_path, text, shown):
    (tmp_path / "c.yaml").write_text(text)
    code, lines = _err(["evaluate", "coverage", "--config", tmp_path / "c.yaml", "-o", tmp_path / "o"])
    assert code == 2 and len(lines) == 1 and str(tmp_path / "c.yaml") in lines[0] and shown in lines[0], lines


@pytest.mark.slow
def test_evo_trajectory_options(tmp_path):
    t = np.arange(0, 20.0, 0.1)
    ref = np.column_stack([t, np.cos(t / 3), np.sin(t / 3), 0 * t, 0 * t, 0 * t, 0 * t, 1 + 0 * t])
    est = ref.copy()
    est[:, 1:3] = 2.0 * est[:, 1:3] + 1.0  # scaled and shifted: Sim(3) removes both
    np.savetxt(tmp_path / "ref.txt", ref)
    np.savetxt(tmp_path / "est.txt", est)
    res = CliRunner().invoke(app, ["evaluate", "trajectory", str(tmp_path / "ref.txt"), str(tmp_path / "est.txt"),
                                   "-r", "trans_part", "-d", "1", "-u", "m", "-s", "-a", "-o", str(tmp_path / "o")])
    assert res.exit_code == 0, res.output
    s = json.loads((tmp_path / "o" / "trajectory.json").read_text())
    assert s["alignment"] == "sim3" and s["ape"]["rmse"] < 1e-6 and s["scale"] == pytest.approx(0.5, rel=1e-6)


def test_zero_length_waypoint_segment_is_refused(tmp_path):
    code, lines = _err(["simulate", "mapping", "--waypoints", "1,1;1,1", "-o", tmp_path / "m"])
    assert code == 2 and len(lines) == 1 and "zero length" in lines[0], lines


@pytest.mark.parametrize("args, expected, note", [([], "reports_out", False), (["-o", "e"], "e", False),
                                                  (["--out", "d"], "d", True)])
def test_reproduce_output_default_and_deprecated_out(monkeypatch, args, expected, note):
    import types

    import reports.reproduce

    seen = {}

    def fake(out, **kwargs):
        seen["out"] = out
        return {"total_seconds": 0.0, "stages": []}, types.SimpleNamespace(sections=[], not_run=[], html="r.html",
                                                                           pdf=None)

    monkeypatch.setattr(reports.reproduce, "reproduce", fake)
    res = CliRunner().invoke(app, ["reproduce", *args])
    assert res.exit_code == 0, res.output
    assert seen["out"] == expected
    assert ("deprecated" in res.output) == note
