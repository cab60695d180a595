"""Unknowns of eq. 13 and their manifold updates (step 5 of eq. 13).

* Mirror plane [n d] in the mirror frame with |n| = 1 (eq. 5): updated in the 2-D tangent
  space of the unit sphere, n ← normalise(n + B·δ), B an orthonormal basis of n⊥.
* Axis (py, pz, fi, ka) of M_cal (px and om fixed by gauge, DESIGN.md §3): additive.
* Station poses T (Livox → world): left se(3) perturbation T ← exp(ξ)·T, ξ = (v, w), so the
  Tait-Bryan singularity at fi = ±90° (Livox pointing up) never enters the solver.

* Encoder harmonics (a_1, b_1, ..., a_K, b_K) of θ = r + Σ_k (a_k cos k·r + b_k sin k·r)
  (issue 17, `toolkit.geometry.mirror.encoder_angle`): additive. The constant term is not a
  parameter: it is the azimuth of the normal about the axis, already in the plane.

The reduced calibration vector has 7 + 2K entries: (δ1, δ2, δd, δpy, δpz, δfi, δka, δa_1, δb_1, ...).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from toolkit.geometry.mirror import axis_pose, encoder_angle, project
from toolkit.geometry.se3 import exp_se3

N_CALIB = 7  # without harmonics; `MirrorParams.n_reduced` is the general size
N_POSE = 6
CALIB_NAMES = ("a", "b", "c", "d", "py", "pz", "fi", "ka")
REDUCED_NAMES = ("normal_u", "normal_v", "d", "py", "pz", "fi", "ka")


def harmonic_names(n_harmonics: int) -> tuple[str, ...]:
    """('a1', 'b1', 'a2', 'b2', ...) for K harmonics."""
    return tuple(f"{c}{k}" for k in range(1, n_harmonics + 1) for c in "ab")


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
    harmonics: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (a_1, b_1, ..., a_K, b_K) rad

    def __post_init__(self) -> None:
        self.plane = np.asarray(self.plane, dtype=float).reshape(4).copy()
        self.axis = np.asarray(self.axis, dtype=float).reshape(4).copy()
        self.harmonics = np.asarray(self.harmonics, dtype=float).reshape(-1).copy()
        if len(self.harmonics) % 2:
            raise ValueError("harmonics come in (a_k, b_k) pairs")
        norm = np.linalg.norm(self.plane[:3])
        if not norm > 0:
            raise ValueError("mirror plane normal must not be zero")
        self.plane /= norm

    @property
    def n_harmonics(self) -> int:
        return len(self.harmonics) // 2

    @property
    def n_reduced(self) -> int:
        """Size of the reduced calibration vector: 7 + 2K."""
        return N_CALIB + len(self.harmonics)

    def names(self) -> tuple[str, ...]:
        """Names of the full parameter vector (a, b, c, d, py, pz, fi, ka, a1, b1, ...)."""
        return CALIB_NAMES + harmonic_names(self.n_harmonics)

    def reduced_names(self) -> tuple[str, ...]:
        return REDUCED_NAMES + harmonic_names(self.n_harmonics)

    def angle(self, reading: np.ndarray) -> np.ndarray:
        """Mirror angle θ of encoder readings r with this calibration's harmonics."""
        return encoder_angle(reading, self.harmonics)

    def project(self, raw: np.ndarray, reading: np.ndarray, model: str) -> np.ndarray:
        """Raw Livox points at encoder readings → Livox-frame points (eq. 4–11, harmonics applied)."""
        return project(raw, self.angle(reading), self.plane, self.axis_T, model)

    @property
    def axis_T(self) -> np.ndarray:
        """M_cal as a 4×4 pose."""
        return axis_pose(*self.axis)

    def basis(self) -> np.ndarray:
        """Tangent basis B (3,2) of the current normal."""
        return tangent_basis(self.plane[:3])

    def reduce_jacobians(self, d_plane: np.ndarray, d_axis: np.ndarray,
                         d_harmonics: np.ndarray | None = None) -> np.ndarray:
        """(N,3,4)+(N,3,4)(+(N,3,2K)) Jacobians w.r.t. (a,b,c,d), axis (, harmonics) →
        (N,3,7+2K) w.r.t. the reduced vector."""
        J = np.empty(d_plane.shape[:-1] + (self.n_reduced,))
        J[..., :2] = d_plane[..., :3] @ self.basis()
        J[..., 2] = d_plane[..., 3]
        J[..., 3:N_CALIB] = d_axis
        if self.n_harmonics:
            J[..., N_CALIB:] = d_harmonics
        return J

    def retract(self, delta: np.ndarray) -> MirrorParams:
        """Apply a reduced step (7+2K,) on the manifold (unit normal kept)."""
        delta = np.asarray(delta, dtype=float)
        n = self.plane[:3] + self.basis() @ delta[:2]
        norm = np.linalg.norm(n)
        plane = np.concatenate([n / norm, [self.plane[3] + delta[2]]])
        return MirrorParams(plane, self.axis + delta[3:7], self.harmonics + delta[N_CALIB:])

    def full_from_reduced(self) -> np.ndarray:
        """G (8+2K, 7+2K): d(a,b,c,d,py,pz,fi,ka,a1,b1,...)/d(reduced), to map covariances."""
        m = len(self.harmonics)
        G = np.zeros((8 + m, N_CALIB + m))
        G[:3, :2] = self.basis()
        G[3, 2] = 1.0
        G[4:8, 3:7] = np.eye(4)
        G[8:, 7:] = np.eye(m)
        return G


def retract_pose(T: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """Left se(3) update T ← exp(ξ)·T (ξ translation first)."""
    return exp_se3(np.asarray(xi, dtype=float)) @ np.asarray(T, dtype=float)
