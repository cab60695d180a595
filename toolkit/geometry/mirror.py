"""The rotating planar mirror model (paper §2.2, eq. 4–12) and its analytic Jacobians.

A raw Livox point p = L·b (unit ray b, measured length L) was reflected by the mirror plane
[n d]_θ = [n d]_mirror · (M_cal·Rx(θ))⁻¹ (eq. 7–9) at encoder angle θ.

* ``model="physical"`` (default, DESIGN.md §3): the beam hits the mirror at P_int = t·b with
  t = −d/(n·b) (eq. 6), leaves along r = b − 2(b·n)n and travels the rest L − t, so
  P = P_int + r·(L − t). Algebraically this is the reflection of p across the mirror plane,
  P = p − 2(n·p + d)·n, which is how it is computed (and why the inverse, world → raw, is the
  same reflection).
* ``model="paper"``: eq. 10–11 as printed, P = −(P_int + r_d·(L − |P_int|)) with
  r_d = 2(b·n)n − b. It places the mirror hit at −P_int; kept so the paper's numbers can be
  reproduced and compared.

Jacobians are with respect to the mirror plane (a, b, c, d) taken as four free numbers (the
solver keeps |n| = 1), the axis (py, pz, fi, ka) of M_cal = TB(0, py, pz, 0, fi, ka) and a left
se(3) perturbation xi = (v, w) of the station pose, T ← exp(xi)·T (eq. 12–13).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from toolkit.constants import COUNTS_PER_REV, NOMINAL_DISTANCE_M, NOMINAL_TILT_DEG
from toolkit.geometry.se3 import skew
from toolkit.geometry.tait_bryan import pose_from_tait_bryan, rot_x

MODELS = ("physical", "paper")

_EY = skew(np.array([0.0, 1.0, 0.0]))
_EZ = skew(np.array([0.0, 0.0, 1.0]))


def axis_pose(py: float = 0.0, pz: float = 0.0, fi: float = 0.0, ka: float = 0.0) -> np.ndarray:
    """M_cal: the rotation axis pose TB(px=0, py, pz, om=0, fi, ka) (gauge of DESIGN.md §3)."""
    return pose_from_tait_bryan([0.0, py, pz, 0.0, fi, ka])


def nominal_mirror_plane(normal_azimuth_rad: float = 0.0,
                         tilt_deg: float = NOMINAL_TILT_DEG,
                         distance_m: float = NOMINAL_DISTANCE_M) -> np.ndarray:
    """Nominal mirror plane in the mirror frame: crosses the X axis `distance_m` ahead, its
    normal (facing the Livox) is 90° − tilt from the axis, rotated `normal_azimuth_rad` about X."""
    cone = np.deg2rad(90.0 - tilt_deg)
    n = np.array([-np.cos(cone), np.sin(cone) * np.cos(normal_azimuth_rad),
                  np.sin(cone) * np.sin(normal_azimuth_rad)])
    return np.array([n[0], n[1], n[2], -distance_m * n[0]])


def angle_from_counts(count: np.ndarray, counts_per_rev: int = COUNTS_PER_REV) -> np.ndarray:
    """Encoder angle θ = 2π·count / counts_per_rev (DESIGN.md §3)."""
    return 2.0 * np.pi * np.asarray(count, dtype=float) / counts_per_rev


def encoder_angle(reading: np.ndarray, harmonics: np.ndarray | None = None) -> np.ndarray:
    """Mirror angle θ from the encoder reading r with harmonic errors (issue 17):
    θ = r + Σ_k (a_k cos k·r + b_k sin k·r), k = 1..K, `harmonics` = (a_1, b_1, a_2, b_2, ...).

    A ring encoder mounted off-centre errs by a first harmonic, an elliptic ring by a second.
    The constant term is left out: it is the mirror normal's azimuth about the axis.
    """
    r = np.asarray(reading, dtype=float)
    if harmonics is None or len(harmonics) == 0:
        return r
    h = np.asarray(harmonics, dtype=float).reshape(-1, 2)
    out = r.copy()
    for k, (a, b) in enumerate(h, start=1):  # loop over K (≤ a few), vectorised over points
        out += a * np.cos(k * r) + b * np.sin(k * r)
    return out


def harmonic_basis(reading: np.ndarray, n_harmonics: int) -> np.ndarray:
    """dθ/d(a_1, b_1, ..., a_K, b_K) at readings r: (N, 2K) columns cos k·r, sin k·r."""
    r = np.asarray(reading, dtype=float).reshape(-1)
    k = np.arange(1, n_harmonics + 1)
    kr = r[:, None] * k[None, :]
    out = np.empty((r.shape[0], 2 * n_harmonics))
    out[:, 0::2] = np.cos(kr)
    out[:, 1::2] = np.sin(kr)
    return out


def mirror_plane_at(mirror_plane: np.ndarray, axis_T: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Mirror plane in the Livox frame at encoder angles θ (N,) → (N,4) (eq. 7–9).

    [n d]_θ = [n d]·(M_cal·Rx(θ))⁻¹, i.e. n_θ = R_cal·Rx(θ)·n and d_θ = d − n_θ·t_cal
    (computed as `_PlaneOfAngle`, linear in cos θ and sin θ).
    """
    theta = np.atleast_1d(np.asarray(theta, dtype=float))
    n, d = _PlaneOfAngle(np.asarray(mirror_plane, dtype=float), np.asarray(axis_T, dtype=float)).at(theta)
    return np.column_stack([*n, d])


def _check(points: np.ndarray, theta: np.ndarray, model: str) -> tuple[np.ndarray, np.ndarray]:
    if model not in MODELS:
        raise ValueError(f"unknown mirror model {model!r}; expected one of {MODELS}")
    P = np.asarray(points, dtype=float).reshape(-1, 3)
    th = np.asarray(theta, dtype=float).reshape(-1)
    if th.shape[0] != P.shape[0]:
        raise ValueError(f"{P.shape[0]} points but {th.shape[0]} angles")
    return P, th


_BLOCK_ROWS = 1 << 16  # rows per cache-sized block: the chain of elementwise ops stays in L2


def project(points: np.ndarray, theta: np.ndarray, mirror_plane: np.ndarray, axis_T: np.ndarray,
            model: str = "physical") -> np.ndarray:
    """Raw Livox points (N,3) at mirror angles θ (N,) → 3-D points in the Livox frame (eq. 4–11).

    `mirror_plane` must have a unit normal. Points at the origin (no return) map to NaN in the
    paper model. Work is done in cache-sized blocks of rows (a loop over blocks, not points).
    """
    P, th = _check(points, theta, model)
    plane_of_angle = _PlaneOfAngle(np.asarray(mirror_plane, dtype=float), np.asarray(axis_T, dtype=float))
    out = np.empty_like(P)
    for start in range(0, P.shape[0], _BLOCK_ROWS):
        block = slice(start, start + _BLOCK_ROWS)
        _project_block(P[block], th[block], plane_of_angle, model, out[block])
    return out


class _PlaneOfAngle:
    """The mirror plane at angle θ as n_θ = a + b·cos θ + c·sin θ and d_θ = e − f·cos θ − g·sin θ.

    Eq. 7–9 expanded: R_cal·Rx(θ)·n is linear in cos θ and sin θ, so a block of angles needs six
    products per component instead of a 3×3 product per point.
    """

    def __init__(self, mirror_plane: np.ndarray, axis_T: np.ndarray) -> None:
        R, t, n = axis_T[:3, :3], axis_T[:3, 3], mirror_plane[:3]
        self.a = R[:, 0] * n[0]
        self.b = R[:, 1] * n[1] + R[:, 2] * n[2]
        self.c = R[:, 2] * n[1] - R[:, 1] * n[2]
        self.e, self.f, self.g = mirror_plane[3] - self.a @ t, self.b @ t, self.c @ t

    def at(self, theta: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
        """([n_x, n_y, n_z], d) at angles θ."""
        cos, sin = np.cos(theta), np.sin(theta)
        n = [self.a[k] + self.b[k] * cos + self.c[k] * sin for k in range(3)]
        return n, self.e - self.f * cos - self.g * sin


def _project_block(P: np.ndarray, th: np.ndarray, plane_of_angle: _PlaneOfAngle, model: str,
                   out: np.ndarray) -> None:
    n, d = plane_of_angle.at(th)
    p = (P[:, 0], P[:, 1], P[:, 2])
    if model == "physical":  # reflection across the plane: p − 2(n·p + d)·n
        e = n[0] * p[0] + n[1] * p[1] + n[2] * p[2] + d
        e *= -2.0
        for k in range(3):
            out[:, k] = p[k] + e * n[k]
        return
    L = np.sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2])
    with np.errstate(invalid="ignore", divide="ignore"):
        inv_L = 1.0 / L
        b = [pk * inv_L for pk in p]  # unit ray (eq. 5)
        s = n[0] * b[0] + n[1] * b[1] + n[2] * b[2]
        t = -d / s  # hit point t·b on the mirror (eq. 6)
        rest = L - np.abs(t)  # length left after the mirror, along the reflected ray (eq. 10–11)
        for k in range(3):
            out[:, k] = -(t * b[k] + (2.0 * s * n[k] - b[k]) * rest)


@dataclass
class ProjectionJacobians:
    """World points and their Jacobians (eq. 13's linearisation)."""

    points: np.ndarray  # (N,3) world (or Livox frame when no station pose)
    d_plane: np.ndarray  # (N,3,4) w.r.t. mirror plane (a, b, c, d)
    d_axis: np.ndarray  # (N,3,4) w.r.t. (py, pz, fi, ka)
    d_pose: np.ndarray  # (N,3,6) w.r.t. left se(3) perturbation (v, w) of the station pose
    d_theta: np.ndarray | None = None  # (N,3) w.r.t. the mirror angle θ (for encoder harmonics)


def project_jacobians(points: np.ndarray, theta: np.ndarray, mirror_plane: np.ndarray,
                      axis_params: np.ndarray, station_T: np.ndarray | None = None,
                      model: str = "physical") -> ProjectionJacobians:
    """Project and differentiate: world point W = T_station · P(p, θ; plane, axis).

    `axis_params` = (py, pz, fi, ka). Analytic derivatives; vectorised over N.
    """
    P, th = _check(points, theta, model)
    plane = np.asarray(mirror_plane, dtype=float)
    py, pz, fi, ka = (float(v) for v in axis_params)
    T_ax = axis_pose(py, pz, fi, ka)
    t_c = T_ax[:3, 3]
    Rx = rot_x(th)
    R_c = T_ax[:3, :3]
    R_th = np.einsum("ij,njk->nik", R_c, Rx)
    n0 = plane[:3]
    n = R_th @ n0  # (N,3)
    d = plane[3] - n @ t_c

    # dP/dn_θ (N,3,3) and dP/dd_θ (N,3) for the chosen model.
    eye = np.eye(3)
    if model == "physical":
        e = np.einsum("ij,ij->i", n, P) + d
        out = P - 2.0 * e[:, None] * n
        A = -2.0 * (n[:, :, None] * P[:, None, :] + e[:, None, None] * eye)
        c = -2.0 * n
    else:
        L = np.linalg.norm(P, axis=1)
        b = P / L[:, None]
        s = np.einsum("ij,ij->i", n, b)
        t = -d / s
        r = b - 2.0 * s[:, None] * n
        rest = (L - np.abs(t))
        out = -t[:, None] * b + r * rest[:, None]
        g = b + r * np.sign(t)[:, None]  # dP = -g dt + rest dr
        dt_dn = -(t / s)[:, None] * b  # (N,3)
        dt_dd = -1.0 / s
        dr_dn = -2.0 * (n[:, :, None] * b[:, None, :] + s[:, None, None] * eye)
        A = -g[:, :, None] * dt_dn[:, None, :] + rest[:, None, None] * dr_dn
        c = -g * dt_dd[:, None]

    # Chain to the mirror-frame plane (a, b, c, d).
    Rt_tc = np.einsum("nji,j->ni", R_th, t_c)  # R_θᵀ t_c
    d_plane = np.empty((P.shape[0], 3, 4))
    d_plane[:, :, :3] = A @ R_th - c[:, :, None] * Rt_tc[:, None, :]
    d_plane[:, :, 3] = c
    # Chain to the axis (py, pz, fi, ka).
    d_axis = np.empty((P.shape[0], 3, 4))
    d_axis[:, :, 0] = -c * n[:, 1:2]
    d_axis[:, :, 1] = -c * n[:, 2:3]
    dn_fi = n @ _EY.T  # [e_y]× n
    dn_ka = np.einsum("ij,nj->ni", R_c @ _EZ, np.einsum("nij,j->ni", Rx, n0))
    for k, dn in ((2, dn_fi), (3, dn_ka)):
        d_axis[:, :, k] = np.einsum("nij,nj->ni", A, dn) - c * (dn @ t_c)[:, None]
    # Mirror angle: dn_θ/dθ = R_cal·Rx(θ)·[e_x]×·n (Rx and [e_x]× commute), d_θ = d − n_θ·t_cal.
    dn_th = np.einsum("nij,j->ni", R_th, np.cross([1.0, 0.0, 0.0], n0))
    d_theta = np.einsum("nij,nj->ni", A, dn_th) - c * (dn_th @ t_c)[:, None]

    if station_T is None:
        W = out
        R_s = eye
    else:
        T_s = np.asarray(station_T, dtype=float)
        R_s = T_s[:3, :3]
        W = out @ R_s.T + T_s[:3, 3]
        d_plane = np.einsum("ij,njk->nik", R_s, d_plane)
        d_axis = np.einsum("ij,njk->nik", R_s, d_axis)
        d_theta = d_theta @ R_s.T
    d_pose = np.empty((P.shape[0], 3, 6))
    d_pose[:, :, :3] = eye
    d_pose[:, :, 3:] = -skew(W)
    return ProjectionJacobians(points=W, d_plane=d_plane, d_axis=d_axis, d_pose=d_pose, d_theta=d_theta)


def reflect_to_raw(world_points_livox: np.ndarray, theta: np.ndarray, mirror_plane: np.ndarray,
                   axis_T: np.ndarray) -> np.ndarray:
    """Inverse of the physical model: Livox-frame 3-D points → raw Livox points (same reflection)."""
    return project(world_points_livox, theta, mirror_plane, axis_T, model="physical")


__all__ = [
    "COUNTS_PER_REV", "NOMINAL_TILT_DEG", "NOMINAL_DISTANCE_M", "MODELS", "axis_pose",
    "nominal_mirror_plane", "angle_from_counts", "encoder_angle", "harmonic_basis", "mirror_plane_at", "project", "project_jacobians",
    "ProjectionJacobians", "reflect_to_raw",
]
