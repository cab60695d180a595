"""Trajectories in the TUM text format (``t x y z qx qy qz qw``), as read and written by evo.

Only the file format lives here: the trajectory itself is `toolkit.geometry.Trajectory`
(timestamps (N,) in seconds, poses (N,4,4), DESIGN.md §3), re-exported under its old name
``toolkit.io.trajectory.Trajectory`` for existing callers.
"""

from __future__ import annotations

import io
import logging
import os
from pathlib import Path

import numpy as np

from toolkit.errors import InputError
from toolkit.geometry.trajectory import BLOCK, Trajectory
from toolkit.io.atomic import atomic_path

log = logging.getLogger(__name__)


def read_tum(path: str | os.PathLike) -> Trajectory:
    """Read a TUM trajectory; ``#`` comments and blank lines skipped, commas accepted.

    Raises :class:`InputError` naming the line of the first malformed row, a zero quaternion
    or timestamps that go backwards.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: file not found")
    text = p.read_text(encoding="utf-8", errors="replace")
    rows: list[str] = []
    lines: list[int] = []
    for i, raw in enumerate(text.splitlines(), start=1):
        s = raw.split("#", 1)[0].strip()
        if s:
            rows.append(s.replace(",", " "))
            lines.append(i)
    if not rows:
        raise InputError(f"{p}: no trajectory rows")
    try:
        a = np.loadtxt(io.StringIO("\n".join(rows)), dtype=np.float64, ndmin=2)
        ok = a.shape[1] == 8
    except ValueError:
        ok = False
    if not ok:
        for s, ln in zip(rows, lines, strict=True):
            parts = s.split()
            try:
                [float(v) for v in parts]
            except ValueError:
                raise InputError(f"{p}: line {ln}: not a number in {s[:60]!r}") from None
            if len(parts) != 8:
                raise InputError(
                    f"{p}: line {ln}: expected 8 values (t x y z qx qy qz qw), found {len(parts)}"
                )
        raise InputError(f"{p}: malformed TUM rows")
    bad = ~np.isfinite(a).all(axis=1)
    if bad.any():
        raise InputError(f"{p}: line {lines[int(np.flatnonzero(bad)[0])]}: non-finite value")
    qn = np.linalg.norm(a[:, 4:8], axis=1)
    if np.any(qn < 1e-9):
        raise InputError(f"{p}: line {lines[int(np.flatnonzero(qn < 1e-9)[0])]}: zero quaternion")
    back = np.flatnonzero(np.diff(a[:, 0]) < 0)
    if back.size:
        raise InputError(f"{p}: line {lines[int(back[0]) + 1]}: timestamp goes backwards")
    return Trajectory.from_tum_array(a)


#: Rows formatted at a time by `write_tum`: the text of a long trajectory is never held whole
#: (a 1 h EKF trajectory at 100 Hz, 360 k rows, took 111 MiB more RSS as one string).
TUM_BLOCK_ROWS = BLOCK


def write_tum(path: str | os.PathLike, traj: Trajectory) -> Path:
    """Write ``t x y z qx qy qz qw`` rows atomically (9 decimals for time, full precision poses),
    block by block."""
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        for s in range(0, len(traj), TUM_BLOCK_ROWS):
            block = Trajectory(traj.t[s:s + TUM_BLOCK_ROWS], traj.poses[s:s + TUM_BLOCK_ROWS])
            np.savetxt(f, block.to_tum_array(), fmt=["%.9f"] + ["%.17g"] * 7)
    return Path(path)


__all__ = ["Trajectory", "read_tum", "write_tum"]
