"""Tait-Bryan poses (px, py, pz, om, fi, ka) with R = Rx(om)·Ry(fi)·Rz(ka).

This is the convention of the paper and of its reference implementation, so station poses
and calibration values can be compared with theirs. fi = ±90° (the rig's usual pose, Livox
pointing up) is a gimbal lock: om and ka are then not separable and we return ka = 0.
"""

from __future__ import annotations

import numpy as np


def _axis_rotation(a: float | np.ndarray, axis: int) -> np.ndarray:
    """Right-handed rotation by a (rad) about coordinate axis 0, 1 or 2; (3,3) or (N,3,3)."""
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a), np.sin(a)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R = np.zeros(a.shape + (3, 3))
    R[..., axis, axis] = 1.0
    R[..., i, i], R[..., i, j] = c, -s
    R[..., j, i], R[..., j, j] = s, c
    return R


def rot_x(a: float | np.ndarray) -> np.ndarray:
    """Rotation about X by angle a (rad); (3,3) or (N,3,3) for array input."""
    return _axis_rotation(a, 0)


def rot_y(a: float | np.ndarray) -> np.ndarray:
    """Rotation about Y by angle a (rad)."""
    return _axis_rotation(a, 1)


def rot_z(a: float | np.ndarray) -> np.ndarray:
    """Rotation about Z by angle a (rad)."""
    return _axis_rotation(a, 2)


def rotation_from_tait_bryan(om: float, fi: float, ka: float) -> np.ndarray:
    """R = Rx(om)·Ry(fi)·Rz(ka)."""
    return rot_x(om) @ rot_y(fi) @ rot_z(ka)


def pose_from_tait_bryan(tb) -> np.ndarray:
    """4×4 pose from (px, py, pz, om, fi, ka)."""
    px, py, pz, om, fi, ka = (float(v) for v in np.asarray(tb, dtype=float).reshape(6))
    T = np.eye(4)
    T[:3, :3] = rotation_from_tait_bryan(om, fi, ka)
    T[:3, 3] = (px, py, pz)
    return T


def tait_bryan_from_pose(T: np.ndarray) -> np.ndarray:
    """(px, py, pz, om, fi, ka) of a 4×4 pose; at fi = ±90° returns ka = 0."""
    T = np.asarray(T, dtype=float)
    R = T[:3, :3]
    s_fi = float(np.clip(R[0, 2], -1.0, 1.0))
    fi = float(np.arcsin(s_fi))
    if abs(s_fi) < 1.0 - 1e-12:
        om = float(np.arctan2(-R[1, 2], R[2, 2]))
        ka = float(np.arctan2(-R[0, 1], R[0, 0]))
    else:
        # Gimbal lock: R = Rx(om)·Ry(±90°) with ka folded into om.
        fi = float(np.copysign(np.pi / 2, s_fi))
        om = float(np.arctan2(R[2, 1], R[1, 1]))
        ka = 0.0
    return np.array([T[0, 3], T[1, 3], T[2, 3], om, fi, ka])
