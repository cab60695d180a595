"""Capture time reliability through `mirrorlidar sync` (issue 18): host-clock steps, timestamp types.

Each case builds its bad capture here (tests/helpers/synth.py writes captures with known truth),
runs the CLI and grades the points against the truth: a step of the host clock, of any size and
sign, must not move a single point by a whole second, and the health JSON says what was re-anchored.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from cli.main import app
from tests.helpers.grading import grade
from tests.helpers.synth import make_capture
from toolkit.io.tables import read_table

#: whole `mirrorlidar sync` runs per clock fault: the whole module is left out of `make test-fast`
pytestmark = pytest.mark.slow


def run(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def leftovers(folder: Path) -> list[str]:
    """Temporary files of a writer left in `folder`."""
    return sorted(p.name for p in folder.iterdir() if ".part" in p.name)


@pytest.mark.parametrize(("step", "method"), [(-1.0, "robust"), (-1.0, "helper"), (1.0, "robust"),
                                              (-2.0, "robust"), (-2.0, "helper"), (2.0, "helper"),
                                              (-3600.0, "robust")])
def test_host_clock_step_never_mis_times_points(tmp_path, step, method):
    cap = tmp_path / "step.pcap"
    truth = make_capture(cap, seconds=3.0, seed=31, host_steps=((18.6, step),))
    out = tmp_path / "out.parquet"
    r = run("sync", cap, "-o", out, "--method", method)
    assert r.exit_code == 0, r.output
    tab = read_table(out)
    g = grade(tab, truth)
    assert g["whole_second_errors"] == 0, g
    assert g["time_max_us"] < 10 and g["angle_p99_deg"] < 0.03
    assert g["n_found"] == g["n_out"] == g["unique_found"] >= 0.99 * g["n_expected"]
    h = json.loads(out.with_name("out.health.json").read_text())
    hc = h["host_clock"]
    assert hc["steps"] == 1 and abs(hc["step_list"][0]["step_s"] - step) < 0.002
    # everything after 18.6 s (a third of the capture, both streams) was re-anchored
    after = (truth.t[:, 0] > 18.6) & truth.delivered
    assert abs(hc["reanchored_packets"]["livox"] - after.sum()) <= 0.01 * after.sum() + 5
    assert hc["reanchored_packets"]["encoder"] > 1000
    assert h["methods"]["disagreeing_packets"] == 0
    assert leftovers(tmp_path) == []


def test_no_step_is_found_in_a_capture_with_late_bursts(tmp_path):
    cap = tmp_path / "late.pcap"
    truth = make_capture(cap, seconds=3.0, seed=32, burst_delay=(0.05, 0.08))
    out = tmp_path / "out.parquet"
    r = run("sync", cap, "-o", out)
    assert r.exit_code == 0, r.output
    h = json.loads(out.with_name("out.health.json").read_text())
    assert h["host_clock"]["steps"] == 0 and h["host_clock"]["reanchored_packets"] == {"livox": 0, "encoder": 0}
    assert grade(read_table(out), truth)["whole_second_errors"] == 0
