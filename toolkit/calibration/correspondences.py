"""Correspondences against the TLS ground truth (step 2 of eq. 13).

`GroundTruth` holds the reference cloud, a SciPy KD-tree over it and, for point-to-plane
residuals, per-point normals and surface variation from the PCA of the k nearest neighbours. `match`
pairs projected points with their nearest reference point within the current radius.
(SciPy's cKDTree: its threaded bulk queries beat per-point Open3D KD-tree calls from Python.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

#: threads per KD-tree query (SciPy `workers`; -1 = all cores)
KD_WORKERS = -1


@dataclass
class GroundTruth:
    """Reference (TLS) cloud with a KD-tree; normals and surface variation λ0/Σλ on demand.

    Normals come from the PCA of each point's `normal_knn` nearest neighbours and are computed
    lazily, only for points that become partners, then cached: a TLS cloud has millions of
    points but a calibration touches a small fraction of them.
    """

    points: np.ndarray
    tree: cKDTree
    normal_knn: int = 20
    _normals: np.ndarray | None = None
    _variation: np.ndarray | None = None

    @classmethod
    def build(cls, points: np.ndarray, normal_knn: int = 20) -> GroundTruth:
        """KD-tree over the reference `points` (M,3)."""
        points = np.ascontiguousarray(points, dtype=float)
        if points.ndim != 2 or points.shape[1] != 3 or len(points) < max(10, normal_knn):
            raise ValueError("ground truth needs (M,3) points, at least max(10, normal_knn)")
        return cls(points, cKDTree(points, balanced_tree=False, compact_nodes=False), int(normal_knn))

    def normals(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Unit normals (K,3) and surface variation (K,) of reference points `idx`."""
        idx = np.asarray(idx, dtype=np.int64)
        if self._normals is None:
            self._normals = np.full((len(self.points), 3), np.nan)
            self._variation = np.full(len(self.points), np.nan)
        todo = np.unique(idx[np.isnan(self._variation[idx])])
        if len(todo):
            _, nb = self.tree.query(self.points[todo], k=self.normal_knn, workers=KD_WORKERS)
            X = self.points[nb]
            X = X - X.mean(axis=1, keepdims=True)
            w, V = np.linalg.eigh(np.einsum("nki,nkj->nij", X, X))
            self._normals[todo] = V[:, :, 0]
            self._variation[todo] = w[:, 0] / np.maximum(w.sum(axis=1), 1e-300)
        return self._normals[idx], self._variation[idx]


@dataclass
class Matches:
    """Indices of matched query points and their reference partners, with NN distances."""

    query: np.ndarray
    target: np.ndarray
    distance: np.ndarray
    normal: np.ndarray | None = None  # partner normals when matched for point-to-plane

    def __len__(self) -> int:
        return len(self.query)


@dataclass
class NearestCache:
    """Nearest reference points of a fixed set of query points across iterations.

    Only points that moved more than `tolerance_m` since their last KD-tree query are queried
    again; the others keep their partner (its distance is recomputed). Late iterations move
    points by far less than the reference spacing, so most of them skip the tree. Meant for
    point-to-plane residuals, where a neighbouring partner lies on the same plane.
    """

    tolerance_m: float
    at: np.ndarray | None = None
    index: np.ndarray | None = None
    bound: float = 0.0

    def nearest(self, gt: GroundTruth, points: np.ndarray, bound: float) -> tuple[np.ndarray, np.ndarray]:
        """(distance, index) like cKDTree.query(k=1, distance_upper_bound=bound)."""
        M = len(gt.points)
        if self.at is None or len(self.at) != len(points) or bound > self.bound:
            todo = np.arange(len(points))
            self.at, self.index = points.copy(), np.full(len(points), M)
        else:
            todo = np.flatnonzero(~(np.linalg.norm(points - self.at, axis=1) <= self.tolerance_m))
        self.bound = bound
        if len(todo):
            _, j = gt.tree.query(points[todo], k=1, distance_upper_bound=bound, workers=KD_WORKERS)
            self.index[todo] = j
            self.at[todo] = points[todo]
        d = np.full(len(points), np.inf)
        ok = self.index < M
        d[ok] = np.linalg.norm(points[ok] - gt.points[self.index[ok]], axis=1)
        d[d > bound] = np.inf
        return d, np.where(ok, self.index, M)


def match(gt: GroundTruth, points: np.ndarray, radius_m: float,
          max_variation: float | None = None, cache: NearestCache | None = None) -> Matches:
    """Nearest reference point of each of `points` (N,3) within `radius_m`.

    With `max_variation` (point-to-plane), partners whose neighbourhood is not planar
    (surface variation above the bound, e.g. edges and clutter) are dropped. With `cache`,
    points that barely moved since the last call keep their partner (see `NearestCache`).
    """
    points = np.asarray(points, dtype=float)
    if cache is not None:
        d, j = cache.nearest(gt, points, radius_m)
    else:
        d, j = gt.tree.query(points, k=1, distance_upper_bound=radius_m, workers=KD_WORKERS)
    q = np.flatnonzero(np.isfinite(d))
    normal = None
    if max_variation is not None:
        normal, variation = gt.normals(j[q])
        keep = variation <= max_variation
        q, normal = q[keep], normal[keep]
    return Matches(q, j[q], d[q], normal)


def nn_distance(gt: GroundTruth, points: np.ndarray, cap_m: float) -> np.ndarray:
    """Nearest-neighbour distances capped at `cap_m` (the score of the azimuth search)."""
    d, _ = gt.tree.query(np.asarray(points, dtype=float), k=1, distance_upper_bound=cap_m, workers=KD_WORKERS)
    return np.minimum(d, cap_m)
