"""Trajectories in the TUM text format (``t x y z qx qy qz qw``), as read and written by evo.

Inside the toolkit a trajectory is a :class:`Trajectory`: timestamps (N,) in seconds and poses
(N,4,4) homogeneous matrices (DESIGN.md §3). ``to_evo()`` / ``from_evo()`` bridge to evo's
``PoseTrajectory3D`` (quaternions w-first there, x-y-z-w in the file).
"""

from __future__ import annotations

import io
import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from toolkit.errors import InputError
from toolkit.io.atomic import write_text_atomic

log = logging.getLogger(__name__)


@dataclass
class Trajectory:
    """Timestamps `t` (N,) s and `poses` (N,4,4) (body → world)."""

    t: np.ndarray
    poses: np.ndarray

    def __post_init__(self) -> None:
        self.t = np.asarray(self.t, dtype=np.float64).reshape(-1)
        self.poses = np.asarray(self.poses, dtype=np.float64).reshape(-1, 4, 4)
        if self.t.shape[0] != self.poses.shape[0]:
            raise ValueError(f"{self.t.shape[0]} timestamps but {self.poses.shape[0]} poses")

    def __len__(self) -> int:
        return self.t.shape[0]

    @property
    def positions(self) -> np.ndarray:
        return self.poses[:, :3, 3]

    @classmethod
    def from_tum_array(cls, a: np.ndarray) -> Trajectory:
        """From rows ``t x y z qx qy qz qw`` (quaternions normalised)."""
        a = np.asarray(a, dtype=np.float64).reshape(-1, 8)
        poses = np.tile(np.eye(4), (a.shape[0], 1, 1))
        if a.shape[0]:
            poses[:, :3, :3] = Rotation.from_quat(a[:, 4:8]).as_matrix()
        poses[:, :3, 3] = a[:, 1:4]
        return cls(a[:, 0], poses)

    def to_tum_array(self) -> np.ndarray:
        """Rows ``t x y z qx qy qz qw`` (qw ≥ 0)."""
        q = Rotation.from_matrix(self.poses[:, :3, :3]).as_quat() if len(self) else np.zeros((0, 4))
        q *= np.where(q[:, 3:4] < 0, -1.0, 1.0)
        return np.column_stack([self.t, self.positions, q])

    def to_evo(self):
        """evo ``PoseTrajectory3D`` with the same poses and timestamps."""
        from evo.core.trajectory import PoseTrajectory3D

        return PoseTrajectory3D(poses_se3=list(self.poses), timestamps=self.t.copy())

    @classmethod
    def from_evo(cls, traj) -> Trajectory:
        return cls(np.asarray(traj.timestamps, dtype=float), np.asarray(traj.poses_se3, dtype=float))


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


def write_tum(path: str | os.PathLike, traj: Trajectory) -> Path:
    """Write ``t x y z qx qy qz qw`` rows atomically (9 decimals for time, full precision poses)."""
    a = traj.to_tum_array()
    buf = io.StringIO()
    np.savetxt(buf, a, fmt=["%.9f"] + ["%.17g"] * 7)
    write_text_atomic(path, buf.getvalue())
    return Path(path)
