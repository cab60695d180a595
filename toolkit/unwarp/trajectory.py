"""Timed pose sequences and their interpolation (paper §5: the pose of every point).

A `Trajectory` holds world←body poses at increasing times. The pose at an arbitrary time is the
spherical linear interpolation (SLERP) of the rotations and the linear interpolation of the
translations between the two neighbouring knots, vectorised over any number of query times (one
call per chunk of points, no per-point Python loop). SLERP is evaluated in closed form on unit
quaternions, q = [sin((1−a)Ω) q₀ + sin(aΩ) q₁] / sin Ω, which gives the same rotations as SciPy's
`Slerp` (tested) about ten times faster — it runs once per point.
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from toolkit.io.trajectory import Trajectory as TrajectoryRecord

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class Trajectory:
    """World←body poses `poses` (N,4,4) at strictly increasing times `t` (N,) in seconds."""

    t: np.ndarray
    poses: np.ndarray

    def __post_init__(self) -> None:
        t = np.asarray(self.t, dtype=np.float64).reshape(-1)
        poses = np.asarray(self.poses, dtype=np.float64).reshape(-1, 4, 4)
        if len(t) != len(poses):
            raise ValueError(f"trajectory: {len(t)} times but {len(poses)} poses")
        if len(t) < 1:
            raise ValueError("trajectory: no poses")
        if len(t) > 1 and np.any(np.diff(t) <= 0):
            raise ValueError("trajectory: times must be strictly increasing")
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "poses", poses)

    @property
    def _quats(self) -> np.ndarray:
        """Knot quaternions (x, y, z, w), signs chosen so consecutive ones are in one hemisphere."""
        q = self.__dict__.get("_q")
        if q is None:
            q = self.rotations.as_quat()
            flip = np.cumsum(np.r_[0, np.einsum("ij,ij->i", q[1:], q[:-1]) < 0]) % 2 == 1
            q[flip] *= -1
            object.__setattr__(self, "_q", q)
        return q

    @property
    def _segments(self) -> tuple[np.ndarray, np.ndarray]:
        """Per knot interval: SLERP angle Ω and 1/sin Ω (0 where the interval does not rotate)."""
        seg = self.__dict__.get("_seg")
        if seg is None:
            q = self._quats
            dot = np.clip(np.einsum("ij,ij->i", q[:-1], q[1:]), -1.0, 1.0)
            omega = np.arccos(dot)
            s = np.sin(omega)
            inv_sin = np.where(s > 1e-9, 1.0 / np.where(s > 1e-9, s, 1.0), 0.0)
            seg = (omega, inv_sin)
            object.__setattr__(self, "_seg", seg)
        return seg

    def __len__(self) -> int:
        return len(self.t)

    @property
    def positions(self) -> np.ndarray:
        """(N,3) translations."""
        return self.poses[:, :3, 3]

    @property
    def rotations(self) -> Rotation:
        """The N rotations as one SciPy `Rotation`."""
        return Rotation.from_matrix(self.poses[:, :3, :3])

    @classmethod
    def from_tum(cls, rows: np.ndarray) -> Trajectory:
        """From TUM rows `t x y z qx qy qz qw` (N,8) (conversion of `toolkit.io.trajectory`)."""
        record = TrajectoryRecord.from_tum_array(rows)
        return cls(record.t, record.poses)

    def to_tum(self) -> np.ndarray:
        """TUM rows `t x y z qx qy qz qw` (N,8)."""
        return TrajectoryRecord(self.t, self.poses).to_tum_array()

    def travelled_distance(self) -> np.ndarray:
        """Cumulative path length (N,) along the positions, starting at 0."""
        steps = np.linalg.norm(np.diff(self.positions, axis=0), axis=1)
        return np.concatenate([[0.0], np.cumsum(steps)])

    def slice(self, t0: float, t1: float) -> Trajectory:
        """Knots with t0 <= t <= t1."""
        keep = (self.t >= t0) & (self.t <= t1)
        return Trajectory(self.t[keep], self.poses[keep])

    def rotation_translation_at(self, t: np.ndarray) -> tuple[Rotation, np.ndarray]:
        """Rotation (SLERP) and translation (linear) at times `t` (M,), clamped to the knot span.

        Returns a SciPy `Rotation` of length M and (M,3) translations, which avoids building
        M 4×4 matrices when only points need transforming.
        """
        tq = np.asarray(t, dtype=np.float64).reshape(-1)
        if len(self.t) == 1:
            rot = Rotation.from_matrix(np.repeat(self.poses[:1, :3, :3], len(tq), axis=0))
            return rot, np.repeat(self.positions[:1], len(tq), axis=0)
        outside = (tq < self.t[0]) | (tq > self.t[-1])
        if np.any(outside):
            log.debug("trajectory: %d of %d query times outside [%.3f, %.3f] s, clamped",
                      int(outside.sum()), len(tq), self.t[0], self.t[-1])
            tq = np.clip(tq, self.t[0], self.t[-1])
        i = np.clip(np.searchsorted(self.t, tq, side="right") - 1, 0, len(self.t) - 2)
        a = (tq - self.t[i]) / (self.t[i + 1] - self.t[i])
        omega, inv_sin = self._segments
        om, inv = omega[i], inv_sin[i]
        w0 = np.where(inv > 0, np.sin((1.0 - a) * om) * inv, 1.0 - a)
        w1 = np.where(inv > 0, np.sin(a * om) * inv, a)
        q = self._quats
        rot = Rotation.from_quat(w0[:, None] * q[i] + w1[:, None] * q[i + 1])
        p = self.positions
        trans = p[i] + a[:, None] * (p[i + 1] - p[i])
        return rot, trans

    def slerp_reference(self, t: np.ndarray) -> Rotation:
        """Rotations at `t` by SciPy's `Slerp` (the reference the closed form is tested against)."""
        return Slerp(self.t, self.rotations)(np.clip(np.asarray(t, dtype=np.float64), self.t[0], self.t[-1]))

    def interpolate(self, t: np.ndarray) -> np.ndarray:
        """World←body poses (M,4,4) at times `t`: SLERP rotation, linear translation."""
        rot, trans = self.rotation_translation_at(t)
        out = np.tile(np.eye(4), (len(trans), 1, 1))
        out[:, :3, :3] = rot.as_matrix()
        out[:, :3, 3] = trans
        return out

    def resample(self, t: np.ndarray) -> Trajectory:
        """The trajectory interpolated at new strictly increasing times."""
        return Trajectory(np.asarray(t, dtype=np.float64), self.interpolate(t))

    def transformed(self, left: np.ndarray | None = None, right: np.ndarray | None = None) -> Trajectory:
        """left · T(t) · right for every pose (e.g. a change of world frame or of body frame)."""
        poses = self.poses
        if left is not None:
            poses = np.einsum("ij,njk->nik", left, poses)
        if right is not None:
            poses = np.einsum("nij,jk->nik", poses, right)
        return Trajectory(self.t, poses)


def slerp_quaternions(q0: np.ndarray, q1: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Row-wise SLERP between unit quaternions q0, q1 (M,4) at fractions a (M,) in [0, 1]."""
    dot = np.einsum("ij,ij->i", q0, q1)
    q1 = np.where(dot[:, None] < 0, -q1, q1)
    dot = np.clip(np.abs(dot), -1.0, 1.0)
    omega = np.arccos(dot)
    s = np.sin(omega)
    small = s < 1e-9
    safe = np.where(small, 1.0, s)
    w0 = np.where(small, 1.0 - a, np.sin((1.0 - a) * omega) / safe)
    w1 = np.where(small, a, np.sin(a * omega) / safe)
    q = w0[:, None] * q0 + w1[:, None] * q1
    return q / np.linalg.norm(q, axis=1, keepdims=True)
