"""Unknowns of eq. 13 and their manifold updates (step 5 of eq. 13).

* Mirror plane [n d] in the mirror frame with |n| = 1 (eq. 5): updated in the 2-D tangent
  space of the unit sphere, n ← normalise(n + B·δ), B an orthonormal basis of n⊥.
* Axis (py, pz, fi, ka) of M_cal (px and om fixed by gauge, DESIGN.md §3): additive.
* Station poses T (Livox → world): left se(3) perturbation T ← exp(ξ)·T, ξ = (v, w), so the
  Tait-Bryan singularity at fi = ±90° (Livox pointing up) never enters the solver.

The reduced calibration vector has 7 entries: (δ1, δ2, δd, δpy, δpz, δfi, δka).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from toolkit.geometry.mirror import axis_pose
from toolkit.geometry.se3 import exp_se3

N_CALIB = 7
N_POSE = 6
CALIB_NAMES = ("a", "b", "c", "d", "py", "pz", "fi", "ka")


def tangent_basis(n: np.ndarray) -> np.ndarray:
    """Orthonormal basis (3,2) of the plane perpendicular to unit vector n."""
    n = np.asarray(n, dtype=float)
    helper = np.eye(3)[int(np.argmin(np.abs(n)))]
    u = np.cross(n, helper)
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    return np.stack([u, v], axis=1)


@dataclass
class MirrorParams:
    """Mirror plane (a, b, c, d) with unit normal and axis (py, pz, fi, ka) (eq. 4–9)."""

    plane: np.ndarray
    axis: np.ndarray = field(default_factory=lambda: np.zeros(4))

    def __post_init__(self) -> None:
        self.plane = np.asarray(self.plane, dtype=float).reshape(4).copy()
        self.axis = np.asarray(self.axis, dtype=float).reshape(4).copy()
        norm = np.linalg.norm(self.plane[:3])
        if not norm > 0:
            raise ValueError("mirror plane normal must not be zero")
        self.plane /= norm

    @property
    def axis_T(self) -> np.ndarray:
        """M_cal as a 4×4 pose."""
        return axis_pose(*self.axis)

    def basis(self) -> np.ndarray:
        """Tangent basis B (3,2) of the current normal."""
        return tangent_basis(self.plane[:3])

    def reduce_jacobians(self, d_plane: np.ndarray, d_axis: np.ndarray) -> np.ndarray:
        """(N,3,4)+(N,3,4) Jacobians w.r.t. (a,b,c,d), axis → (N,3,7) w.r.t. the reduced vector."""
        J = np.empty(d_plane.shape[:-1] + (N_CALIB,))
        J[..., :2] = d_plane[..., :3] @ self.basis()
        J[..., 2] = d_plane[..., 3]
        J[..., 3:] = d_axis
        return J

    def retract(self, delta: np.ndarray) -> MirrorParams:
        """Apply a reduced step (7,) on the manifold (unit normal kept)."""
        delta = np.asarray(delta, dtype=float)
        n = self.plane[:3] + self.basis() @ delta[:2]
        norm = np.linalg.norm(n)
        plane = np.concatenate([n / norm, [self.plane[3] + delta[2]]])
        return MirrorParams(plane, self.axis + delta[3:7])

    def full_from_reduced(self) -> np.ndarray:
        """G (8,7): d(a,b,c,d,py,pz,fi,ka)/d(reduced), to map covariances."""
        G = np.zeros((8, N_CALIB))
        G[:3, :2] = self.basis()
        G[3, 2] = 1.0
        G[4:, 3:] = np.eye(4)
        return G


def retract_pose(T: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """Left se(3) update T ← exp(ξ)·T (ξ translation first)."""
    return exp_se3(np.asarray(xi, dtype=float)) @ np.asarray(T, dtype=float)
