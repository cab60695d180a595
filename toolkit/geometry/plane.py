"""Planes [a b c d] with a·x + b·y + c·z + d = 0 and |(a, b, c)| = 1 (eq. 4–5)."""

from __future__ import annotations

import numpy as np


def transform_plane(plane: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Plane expressed after moving its points by M: [n d]·M⁻¹ (eq. 7–9).

    `plane` (4,) or (N,4); `M` (4,4) or (N,4,4). If x lies on the plane, M·x lies on the result.
    For rigid M = [R, t]: n' = R·n, d' = d − n'·t.
    """
    plane = np.asarray(plane, dtype=float)
    M = np.asarray(M, dtype=float)
    n = plane[..., :3]
    R, t = M[..., :3, :3], M[..., :3, 3]
    n_new = np.einsum("...ij,...j->...i", R, n)
    d_new = plane[..., 3] - np.einsum("...i,...i->...", n_new, t)
    return np.concatenate([n_new, d_new[..., None]], axis=-1)


def point_plane_distance(P: np.ndarray, plane: np.ndarray) -> np.ndarray:
    """Signed distance n·p + d of points (N,3) to a unit-normal plane (4,)."""
    plane = np.asarray(plane, dtype=float)
    return np.asarray(P, dtype=float) @ plane[:3] + plane[3]


def fit_plane_pca(P: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    """PCA plane fit (paper §2, Table 1): normal = eigenvector of the smallest eigenvalue.

    Returns (normal (3,), d, eigenvalues ascending (3,)), the plane passing the centroid.
    """
    P = np.asarray(P, dtype=float)
    if P.ndim != 2 or P.shape[0] < 3:
        raise ValueError("fit_plane_pca needs at least 3 points")
    c = P.mean(axis=0)
    Q = P - c
    cov = Q.T @ Q / P.shape[0]
    w, V = np.linalg.eigh(cov)
    n = V[:, 0]
    return n, float(-n @ c), w
