"""Progress of `map` and `simulate mapping` (issue 16, item 5): with stderr not a terminal (click's
CliRunner), one line per phase with its counts and seconds; the toolkit's phase lines themselves."""

from __future__ import annotations

import json
import logging
import math
import re

import pytest
from click.testing import CliRunner

from cli.main import app
from toolkit.mapping.pipeline import PROGRESS_LOG, phase_progress

SECONDS = re.compile(r" in (\d+\.\d) s$")


def test_phase_progress_logs_one_line_per_finished_loop(caplog):
    seen = []

    def bars(iterable, total=None, desc="", unit="it"):  # a stand-in for tqdm: records what it was given
        seen.append((desc, unit, total))
        return iter(iterable)

    with caplog.at_level(logging.INFO, logger=PROGRESS_LOG.name):
        for wrapped in (phase_progress(bars), phase_progress(None)):
            assert sum(wrapped(range(5), total=5, desc="NDT loop", unit="pair")) == 10
            assert list(wrapped([7], desc="graph", unit="solve")) == [7]
            assert list(wrapped([], desc="unwarp", unit="chunk")) == []
            it = wrapped(range(3), desc="never finished", unit="frame")
            next(it)  # a loop left early reports nothing
    lines = [r.getMessage() for r in caplog.records if r.name == PROGRESS_LOG.name]
    assert [SECONDS.sub("", ln) for ln in lines] == ["NDT loop: 5 pairs", "graph: 1 solve", "unwarp: 0 chunks"] * 2
    assert all(SECONDS.search(ln) for ln in lines)
    assert seen == [("NDT loop", "pair", 5), ("graph", "solve", None), ("unwarp", "chunk", None),
                    ("never finished", "frame", None)]


@pytest.mark.slow
def test_simulate_and_map_print_one_line_per_phase(tmp_path):
    out = tmp_path / "sim"
    res = CliRunner().invoke(app, ["simulate", "mapping", "--waypoints", "10,10;13,10", "--seconds", "12",
                                   "-o", str(out)])
    assert res.exit_code == 0, res.output
    lines = [ln for ln in res.stderr.splitlines() if ln.startswith("simulate mapping: ")]
    assert len(lines) == 2, res.stderr
    n_seg = math.ceil(json.loads((out / "manifest.json").read_text())["parameters"]["seconds"] / 10.0)  # 10 s each
    assert re.fullmatch(rf"simulate mapping: rig: {n_seg} segments? of points in \d+\.\d s", lines[0]), lines
    m = re.fullmatch(r"simulate mapping: written: (\d+) rig returns, 7 files in \d+\.\d s", lines[1])
    assert m and int(m.group(1)) == int(res.stdout.split("points")[1].split()[0])
    # `map` on it: every phase, in order, with the counts the stage records
    res = CliRunner().invoke(app, ["map", str(out / "map.yaml"), "-o", str(tmp_path / "map")])
    assert res.exit_code == 0, res.output
    stats = json.loads((tmp_path / "map" / "stage.json").read_text())["statistics"]
    lines = [ln for ln in res.stderr.splitlines() if ln.startswith("map: ")]
    assert [ln.split(":")[1].strip() for ln in lines] == ["unwarp", "submaps", "NDT consecutive", "graph (first)",
                                                          "NDT loop", "graph (final)", "map write"], lines
    assert all(SECONDS.search(ln) for ln in lines), lines
    n = stats["nodes"]
    assert re.match(r"map: unwarp: [1-9]\d* chunks? in ", lines[0])
    assert lines[1].startswith(f"map: submaps: {n} submaps of ") and f"(of {stats['points_used']} read)" in lines[1]
    assert lines[2].startswith(f"map: NDT consecutive: {2 * n - 3} pairs in ")  # (i, i+1) and (i, i+2)
    assert lines[3].startswith(f"map: graph (first): {n} nodes, ")
    assert lines[6].startswith(f"map: map write: {stats['map_points']} points of {n} submaps into map.ply in ")


def test_bars_on_a_terminal_lines_otherwise(monkeypatch):
    """`map`'s progress: tqdm bars (cli.common.progress) and no phase lines when stderr is a
    terminal; no bars and a line handler otherwise, removed when the command is done."""
    import sys

    import cli.common
    from cli.map import _EchoHandler, phase_reporting

    def handlers():
        return [h for h in PROGRESS_LOG.handlers if isinstance(h, _EchoHandler)]

    monkeypatch.setattr(sys.stderr, "isatty", lambda: True, raising=False)
    with phase_reporting() as prog:
        assert prog is cli.common.progress and not handlers()
    monkeypatch.setattr(sys.stderr, "isatty", lambda: False, raising=False)
    level, propagate = PROGRESS_LOG.level, PROGRESS_LOG.propagate
    with phase_reporting() as prog:
        assert prog is None and len(handlers()) == 1
        assert PROGRESS_LOG.isEnabledFor(logging.INFO) and not PROGRESS_LOG.propagate
    assert not handlers() and (PROGRESS_LOG.level, PROGRESS_LOG.propagate) == (level, propagate)
