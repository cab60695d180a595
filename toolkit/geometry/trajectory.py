"""One trajectory type: timed world←body poses and their interpolation (paper §5: the pose of
every point), used by mapping, unwarping, the simulator, evaluation and the TUM/KITTI readers.

A `Trajectory` holds poses `poses` (N,4,4) at times `t` (N,) in seconds, non-decreasing. Readers
and evaluation may hold poses that share a timestamp (evaluation refuses them with a message
naming the file); interpolation needs strictly increasing times and says so if they are not.
The pose at an arbitrary time is the spherical linear interpolation (SLERP) of the rotations
and the linear interpolation of the translations between the two neighbouring knots,
vectorised over any number of query times (one call per chunk of points, no per-point Python
loop). SLERP is evaluated in closed form on unit quaternions,
q = [sin((1−a)Ω) q₀ + sin(aΩ) q₁] / sin Ω, which gives the same rotations as SciPy's `Slerp`
(tested) about ten times faster — it runs once per point. `to_evo()` / `from_evo()` bridge to
evo's ``PoseTrajectory3D``; `from_tum` / `to_tum` convert TUM rows ``t x y z qx qy qz qw``.
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

log = logging.getLogger(__name__)

_CACHES = ("_q", "_seg")

#: Poses converted at a time by the whole-trajectory conversions (`pose_matrices`, the knot
#: quaternions, `travelled_distance`): SciPy's Rotation conversions build temporaries of ~200 B
#: per pose (the submap builder's setup on a 1 h trajectory at 100 Hz peaked 75 MiB of RSS above
#: its result at once, 20 MiB in blocks; issue 16: memory flat in the run's length).
BLOCK = 20_000


def pose_matrices(xyz: np.ndarray, quat_xyzw: np.ndarray) -> np.ndarray:
    """World←body 4×4 poses (N,4,4) from positions (N,3) and quaternions (N,4, x y z w; normalised
    here), converted `BLOCK` poses at a time (the same values as one conversion of all)."""
    xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    quat = np.asarray(quat_xyzw, dtype=np.float64).reshape(-1, 4)
    poses = np.zeros((len(xyz), 4, 4))
    poses[:, 3, 3] = 1.0
    for a in range(0, len(xyz), BLOCK):
        poses[a:a + BLOCK, :3, :3] = Rotation.from_quat(quat[a:a + BLOCK]).as_matrix()
    poses[:, :3, 3] = xyz
    return poses


@dataclasses.dataclass(eq=False)
class Trajectory:
    """World←body poses `poses` (N,4,4) at non-decreasing times `t` (N,) in seconds.

    Assigning `t` or `poses` re-validates and drops the cached interpolation tables.
    """

    t: np.ndarray
    poses: np.ndarray

    def __post_init__(self) -> None:
        self._check()

    def __setattr__(self, name: str, value: object) -> None:
        if name == "t":
            value = np.asarray(value, dtype=np.float64).reshape(-1)
        elif name == "poses":
            value = np.asarray(value, dtype=np.float64).reshape(-1, 4, 4)
        object.__setattr__(self, name, value)
        if name in ("t", "poses"):
            for k in _CACHES:
                self.__dict__.pop(k, None)
            if "t" in self.__dict__ and "poses" in self.__dict__ and "_checked" in self.__dict__:
                self._check()

    def _check(self) -> None:
        object.__setattr__(self, "_checked", True)
        if len(self.t) != len(self.poses):
            raise ValueError(f"trajectory: {len(self.t)} times but {len(self.poses)} poses")
        if len(self.t) > 1 and np.any(np.diff(self.t) < 0):
            raise ValueError("trajectory: times go backwards")

    def _require_interpolable(self) -> None:
        if len(self.t) < 1:
            raise ValueError("trajectory: no poses to interpolate")
        if len(self.t) > 1 and np.any(np.diff(self.t) <= 0):
            raise ValueError("trajectory: times must be strictly increasing to interpolate")

    @property
    def _quats(self) -> np.ndarray:
        """Knot quaternions (x, y, z, w), signs chosen so consecutive ones are in one hemisphere."""
        q = self.__dict__.get("_q")
        if q is None:
            q = np.empty((len(self.t), 4))
            for a in range(0, len(q), BLOCK):  # not all at once: see BLOCK
                q[a:a + BLOCK] = Rotation.from_matrix(self.poses[a:a + BLOCK, :3, :3]).as_quat()
            # a sign change between neighbours flips every later knot: the parity of the changes so far
            flip = np.logical_xor.accumulate(np.r_[False, np.einsum("ij,ij->i", q[1:], q[:-1]) < 0])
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
        """From TUM rows ``t x y z qx qy qz qw`` (N,8); quaternions normalised."""
        a = np.asarray(rows, dtype=np.float64).reshape(-1, 8)
        # the times copied: a view would keep all of `rows` (64 B per pose) alive with the trajectory
        return cls(a[:, 0].copy(), pose_matrices(a[:, 1:4], a[:, 4:8]))

    def to_tum(self) -> np.ndarray:
        """TUM rows ``t x y z qx qy qz qw`` (N,8), qw ≥ 0."""
        q = Rotation.from_matrix(self.poses[:, :3, :3]).as_quat() if len(self) else np.zeros((0, 4))
        q *= np.where(q[:, 3:4] < 0, -1.0, 1.0)
        return np.column_stack([self.t, self.positions, q])

    # the names the TUM reader's own type had; kept so callers of either type keep working
    from_tum_array = from_tum
    to_tum_array = to_tum

    def to_evo(self):  # -> evo.core.trajectory.PoseTrajectory3D
        """evo ``PoseTrajectory3D`` with the same poses and timestamps."""
        # evo is imported here only: it pulls in matplotlib and pandas (~1 s), which unwarping
        # and mapping never need
        from evo.core.trajectory import PoseTrajectory3D

        return PoseTrajectory3D(poses_se3=list(self.poses), timestamps=self.t.copy())

    @classmethod
    def from_evo(cls, traj: object) -> Trajectory:
        """From an evo ``PoseTrajectory3D``."""
        return cls(np.asarray(traj.timestamps, dtype=float), np.asarray(traj.poses_se3, dtype=float))  # type: ignore[attr-defined]

    def travelled_distance(self) -> np.ndarray:
        """Cumulative path length (N,) along the positions, starting at 0 (the steps computed
        `BLOCK` at a time into the result, then summed in place: no whole-run temporaries)."""
        p = self.positions
        out = np.zeros(max(len(p), 1))
        for a in range(1, len(p), BLOCK):
            b = min(a + BLOCK, len(p))
            out[a:b] = np.linalg.norm(p[a:b] - p[a - 1:b - 1], axis=1)
        return np.cumsum(out, out=out)

    def slice(self, t0: float, t1: float) -> Trajectory:
        """Knots with t0 <= t <= t1."""
        keep = (self.t >= t0) & (self.t <= t1)
        return Trajectory(self.t[keep], self.poses[keep])

    def _knots(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Knot interval `i` and fraction `a` in it of each query time (clamped to the knot span;
        two knots or more)."""
        tq = np.asarray(t, dtype=np.float64).reshape(-1)
        outside = (tq < self.t[0]) | (tq > self.t[-1])
        if np.any(outside):
            log.debug("trajectory: %d of %d query times outside [%.3f, %.3f] s, clamped",
                      int(outside.sum()), len(tq), self.t[0], self.t[-1])
            tq = np.clip(tq, self.t[0], self.t[-1])
        i = np.clip(np.searchsorted(self.t, tq, side="right") - 1, 0, len(self.t) - 2)
        return i, (tq - self.t[i]) / (self.t[i + 1] - self.t[i])

    def rotation_translation_at(self, t: np.ndarray) -> tuple[Rotation, np.ndarray]:
        """Rotation (SLERP) and translation (linear) at times `t` (M,), clamped to the knot span.

        Returns a SciPy `Rotation` of length M and (M,3) translations, which avoids building
        M 4×4 matrices when only points need transforming.
        """
        self._require_interpolable()
        if len(self.t) == 1:
            m = np.asarray(t).size
            rot = Rotation.from_matrix(np.repeat(self.poses[:1, :3, :3], m, axis=0))
            return rot, np.repeat(self.positions[:1], m, axis=0)
        i, a = self._knots(t)
        omega, inv_sin = self._segments
        om, inv = omega[i], inv_sin[i]
        w0 = np.where(inv > 0, np.sin((1.0 - a) * om) * inv, 1.0 - a)
        w1 = np.where(inv > 0, np.sin(a * om) * inv, a)
        q = self._quats
        rot = Rotation.from_quat(w0[:, None] * q[i] + w1[:, None] * q[i + 1])
        p = self.positions
        trans = p[i] + a[:, None] * (p[i + 1] - p[i])
        return rot, trans

    def translation_at(self, t: np.ndarray) -> np.ndarray:
        """The (M,3) translations of `rotation_translation_at` alone (the same values), without
        the SLERP of the rotations (e.g. for positions differentiated in time)."""
        self._require_interpolable()
        if len(self.t) == 1:
            return np.repeat(self.positions[:1], np.asarray(t).size, axis=0)
        i, a = self._knots(t)
        p = self.positions
        return p[i] + a[:, None] * (p[i + 1] - p[i])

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


__all__ = ["BLOCK", "Trajectory", "pose_matrices"]
