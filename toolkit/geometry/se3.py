"""SE(3) and so(3) helpers on 4×4 homogeneous matrices (vectorised where it matters).

Twists are xi = (vx, vy, vz, wx, wy, wz): translation first, rotation second. Perturbations
used by the calibration are *left* ones, T ← exp(xi)·T, so their Jacobians are expressed in
the world frame.
"""

from __future__ import annotations

import numpy as np

_EPS = 1e-10


def skew(w: np.ndarray) -> np.ndarray:
    """Skew-symmetric matrix [w]× of a 3-vector, or (N,3,3) for (N,3) input."""
    w = np.asarray(w, dtype=float)
    out = np.zeros(w.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -w[..., 2], w[..., 1]
    out[..., 1, 0], out[..., 1, 2] = w[..., 2], -w[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -w[..., 1], w[..., 0]
    return out


def exp_so3(w: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: rotation matrix of the rotation vector w (3,) or (N,3)."""
    w = np.asarray(w, dtype=float)
    theta = np.linalg.norm(w, axis=-1)[..., None, None]
    K = skew(w)
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    return np.eye(3) + a * K + b * (K @ K)


def log_so3(R: np.ndarray) -> np.ndarray:
    """Rotation vector of a rotation matrix (inverse of `exp_so3`), robust near 0 and π."""
    R = np.asarray(R, dtype=float)
    cos_t = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    vee = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    sin_t = 0.5 * float(np.linalg.norm(vee))
    # atan2, not arccos: near π arccos's error (~1e-13) divided by a small sin θ cost 1e-9 in w
    theta = np.arctan2(sin_t, cos_t)
    if theta < 1e-8:
        return 0.5 * vee
    if np.pi - theta < 1e-3:  # there sin θ is small, and vee's rounding tilts its axis
        # Near π: axis from the symmetric part, (R + Rᵀ)/2 = cos θ·I + (1 − cos θ)·a·aᵀ
        # (the skew part, sin θ·[a]×, would tilt it by (π − θ)/2)
        B = ((R + R.T) / 2.0 - cos_t * np.eye(3)) / (1.0 - cos_t)
        i = int(np.argmax(np.diag(B)))
        axis = B[:, i] / np.sqrt(max(B[i, i], _EPS))
        if np.dot(axis, vee) < 0:
            axis = -axis
        return axis * theta
    return theta / (2.0 * sin_t) * vee


def _left_jacobian_so3(w: np.ndarray) -> np.ndarray:
    theta = float(np.linalg.norm(w))
    K = skew(w)
    if theta < 1e-8:
        return np.eye(3) + 0.5 * K + K @ K / 6.0
    return (np.eye(3) + (1 - np.cos(theta)) / theta**2 * K
            + (theta - np.sin(theta)) / theta**3 * (K @ K))


def exp_se3(xi: np.ndarray) -> np.ndarray:
    """Exponential map se(3) → SE(3) for xi = (v, w)."""
    xi = np.asarray(xi, dtype=float)
    v, w = xi[:3], xi[3:]
    T = np.eye(4)
    T[:3, :3] = exp_so3(w)
    T[:3, 3] = _left_jacobian_so3(w) @ v
    return T


def log_se3(T: np.ndarray) -> np.ndarray:
    """Logarithm SE(3) → se(3), returning xi = (v, w)."""
    T = np.asarray(T, dtype=float)
    w = log_so3(T[:3, :3])
    v = np.linalg.solve(_left_jacobian_so3(w), T[:3, 3])
    return np.concatenate([v, w])


def make_pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """4×4 pose from a rotation matrix and a translation."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def invert_pose(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform (eq. 8): [Rᵀ, −Rᵀt; 0, 1]; works on (...,4,4)."""
    T = np.asarray(T, dtype=float)
    out = np.zeros_like(T)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def transform_points(T: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Apply T (4,4) or per-point (N,4,4) to points P (N,3) (eq. 1)."""
    T = np.asarray(T, dtype=float)
    P = np.asarray(P, dtype=float)
    if T.ndim == 2:
        return P @ T[:3, :3].T + T[:3, 3]
    return np.einsum("nij,nj->ni", T[:, :3, :3], P) + T[:, :3, 3]
