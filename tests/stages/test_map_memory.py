"""The map stage's allocator setting (issue 16): the run's long-lived per-sample arrays are made
outside glibc's heap, so the memory freed around them goes back to the system."""

from __future__ import annotations

import ctypes.util
import json
import subprocess
import sys

import pytest

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux") or not ctypes.util.find_library("c"),
                                reason="mallopt is a glibc feature")

#: In a fresh process: glibc's dynamic mmap threshold raised by freeing a 16 MiB block (as after
#: parsing a trajectory), then 24 arrays of 2 MiB made (a run's trajectory, IMU and tables, with
#: or without `long_lived_blocks_mapped`), a small allocation after them (the stream's), and the
#: arrays freed: the RSS they leave behind, MiB.
SCRIPT = """
import contextlib, json, sys
import numpy as np
from toolkit.stages.map import long_lived_blocks_mapped

def rss():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096 / 2**20

big = np.ones(2 << 20)
del big
ctx = long_lived_blocks_mapped() if sys.argv[1] == "mapped" else contextlib.nullcontext(False)
before = rss()
with ctx as mapped:
    arrays = [np.ones(1 << 18) for _ in range(24)]
pin = np.ones(1000)
grown = rss() - before
del arrays
print(json.dumps({"mapped": mapped, "grown": grown, "left": rss() - before}))
"""


def _run(mode: str) -> dict:
    out = subprocess.run([sys.executable, "-c", SCRIPT, mode], check=True, capture_output=True, text=True)
    return json.loads(out.stdout)


def test_long_lived_arrays_leave_nothing_in_the_heap():
    heap, mapped = _run("heap"), _run("mapped")
    assert mapped["mapped"] is True
    assert heap["grown"] > 40 and mapped["grown"] > 40  # 48 MiB of arrays made either way
    # in glibc's heap, under a later allocation, the freed arrays usually stay resident (48 MiB
    # when run alone): the growth of the peak RSS with the run's length that `map` showed (640 /
    # 723 / 763 MiB for 150 / 600 / 1200 s). Whether the small allocation lands above them
    # depends on the heap the interpreter's imports left (in the full parallel suite it did not:
    # 0 MiB), so that half is glibc's behaviour, not ours, and is not asserted alone
    assert mapped["left"] < 4, mapped  # each in its own mapping: returned when freed
    assert mapped["left"] <= heap["left"] + 1, (heap, mapped)
