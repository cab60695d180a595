"""The README's tour, run as written (simulations shortened), each step timed: a newcomer's
first hour must not hold surprises."""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
STEP_LIMIT_S = 120.0  # the README promises every step under two minutes on this machine

#: options appended to the tour's simulations so the test stays short (the tour itself is
#: unchanged otherwise: same commands, same arguments, same order)
SHORTER = {
    ("simulate", "calibration"): ["--seconds", "1", "--decimate", "4", "--tls-step-deg", "0.5", "--gt-voxel", "0.1",
                                  "--no-pcap", "--no-e57"],
    ("simulate", "capture"): ["--seconds", "2"],
    ("simulate", "mapping"): ["--seconds", "20"],
    ("simulate", "dem"): ["--rig-seconds", "1", "--als-density", "0.3"],
}


def tour_commands(readme: Path = REPO / "README.md") -> list[list[str]]:
    """The `mirrorlidar` command lines of the README's tour block (continuations joined,
    comments dropped), in order."""
    text = readme.read_text(encoding="utf-8")
    section = text[text.index("### A tour on simulated data"):]
    block = re.search(r"```bash\n(.*?)```", section, flags=re.S).group(1)
    block = re.sub(r"\\\n\s*", " ", block)
    out = []
    for line in block.splitlines():
        words = shlex.split(line, comments=True)
        if words and words[0] == "mirrorlidar":
            out.append(words)
    return out


def test_tour_block_is_found_and_in_order():
    cmds = tour_commands()
    names = [" ".join(c[1:3]) for c in cmds]
    assert names[0] == "simulate calibration" and names[-1].startswith("reproduce")
    traj = next(c for c in cmds if c[1:3] == ["evaluate", "trajectory"])
    assert traj[3].endswith("truth_tum.txt") and traj[4].endswith("trajectory_tum.txt")  # REFERENCE ESTIMATE
    assert any("--vlp16" in c for c in cmds if c[1:3] == ["simulate", "mapping"])
    dem = next(c for c in cmds if c[1:3] == ["evaluate", "dem"])
    assert "--fill-gaps" in dem and ("--auto-sections" in dem or "--polyline" in dem)
    planes = next(c for c in cmds if c[1:3] == ["evaluate", "planes"])
    assert "--sensor" in planes or "--stations-from" in planes


@pytest.mark.slow
def test_readme_tour_runs_as_written(tmp_path):
    exe = Path(sys.executable).with_name("mirrorlidar")
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    times = {}
    for words in tour_commands():
        if words[1] == "reproduce":  # the whole reproduce has its own tests (test_reproduce.py)
            continue
        extra = SHORTER.get(tuple(words[1:3]), [])
        t0 = time.perf_counter()
        r = subprocess.run([str(exe), *words[1:], *extra], cwd=tmp_path, env=env, capture_output=True, text=True,
                           timeout=600)
        dt = time.perf_counter() - t0
        times[" ".join(words[1:3])] = round(dt, 1)
        assert r.returncode == 0, f"{' '.join(words)}\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}"
        assert dt < STEP_LIMIT_S, f"{' '.join(words)} took {dt:.0f} s"
    assert (tmp_path / "eval" / "report.html").is_file() and (tmp_path / "eval" / "report.pdf").is_file()
    html = (tmp_path / "eval" / "report.html").read_text(encoding="utf-8")
    # the report says the data are simulated and names the comparisons by their references
    assert "SIMULATED by mirrorlidar simulate" in html
    assert "the TLS reference" in html and "the VLP-16 map" in html
    print(times)
