"""Correlative heading × translation search over height slabs, and the free-space check (issue 16).

A stop-and-go scan sequence without poses moves several metres and turns freely between scans:
no prediction is near enough for ICP. The search scores every heading (`heading_step_deg`) and
every horizontal offset within `radius_m` of a centre pose at once: the frame and the local map
are rasterised into horizontal cells (`cell_m`) stacked in height slabs (`slab_m`), and for each
heading one FFT cross-correlation summed over the slabs counts the frame's points that land on
occupied map cells (Olson's correlative scan matching, 2009, in 2.5-D). Along a street whose
facades fix only the across-street position, that count is nearly flat: a place 30 m along
scores as well as the true one. What tells them apart is free space: at a wrong place the
frame's rays pass through surfaces the map has seen. The same correlation over the cells the
frame's rays cross before their return (upward rays only, so that no ray grazes the ground)
counts those contradictions, and the score is the share of points on the map minus the
occupied cells the rays cross per ray (about the share of rays that see through the map).

Hand-written: no library offers a correlative search over a 3-D map with a free-space term
(Cartographer's is 2-D and C++); the FFTs are SciPy's, the look-ups SciPy's k-d tree.
"""

from __future__ import annotations

import numpy as np
from scipy import fft as sfft
from scipy.ndimage import binary_dilation
from scipy.spatial.transform import Rotation

from toolkit.mapping._slab_kernel import slab_counts

#: rays rising at least this much (rise over horizontal run) are used for free space: lower
#: ones run along the ground they end on and would contradict any pose
MIN_RAY_SLOPE = 0.1


def yawed(T: np.ndarray, deg: float) -> np.ndarray:
    """`T` turned by `deg` about its own z axis."""
    R = np.eye(4)
    R[:3, :3] = Rotation.from_euler("z", deg, degrees=True).as_matrix()
    return T @ R


def ray_samples(frame: np.ndarray, step_m: float, margin_m: float, near_m: float = 1.0,
                rays: int = 1500) -> tuple[np.ndarray, np.ndarray, int]:
    """(points, ray of each point, number of rays): points along up to `rays` of the frame's
    upward rays (sensor frame), every `step_m` from `near_m` on, space the sensor saw through.
    A point is kept only when it is more than `margin_m` short of its return both along the ray
    and in height: a ray rising slowly to a ceiling runs just under it for metres."""
    p = np.asarray(frame, dtype=np.float64)
    up = p[p[:, 2] > MIN_RAY_SLOPE * np.linalg.norm(p[:, :2], axis=1)]
    if len(up) == 0:
        return np.zeros((0, 3)), np.zeros(0, dtype=np.int64), 0
    up = up[:: max(1, len(up) // rays)]
    r = np.linalg.norm(up, axis=1)
    s = np.arange(near_m, r.max(), step_m)
    pts = (up / r[:, None])[:, None, :] * s[None, :, None]
    inside = (s[None, :] < (r[:, None] - margin_m)) & (pts[:, :, 2] < up[:, None, 2] - margin_m)
    ray = np.broadcast_to(np.arange(len(up))[:, None], inside.shape)
    return pts[inside], ray[inside], len(up)


def see_through_share(tree, frame: np.ndarray, pose: np.ndarray, tolerance_m: float,
                      step_m: float = 0.5, margin_m: float = 1.0) -> float:
    """Share of the frame's upward rays (at `pose`, world←sensor) that pass within `tolerance_m`
    of a map point (`tree`: a k-d tree of the map) before `margin_m` of their return."""
    pts, ray, n = ray_samples(frame, step_m, margin_m, rays=600)
    if n == 0:
        return 0.0
    d, _ = tree.query(pts @ pose[:3, :3].T + pose[:3, 3], distance_upper_bound=tolerance_m, workers=-1)
    return float(len(np.unique(ray[np.isfinite(d)])) / n)


def correlative_search(map_points: np.ndarray, frame: np.ndarray, center: np.ndarray, radius_m: float,
                       max_heading_deg: float = 180.0, cell_m: float = 1.0, slab_m: float = 2.0,
                       heading_step_deg: float = 2.0, candidates: int = 10, distinct_m: float = 3.0,
                       distinct_deg: float = 6.0, free_weight: float = 1.0) -> list[tuple[float, np.ndarray]]:
    """Best poses (world←sensor) of `frame` (sensor-frame points) against `map_points` (world):
    heading about `center`'s z within ±`max_heading_deg`, horizontal offset from its position
    within `radius_m`; `candidates` mutually distinct ones (`distinct_m` / `distinct_deg` apart),
    best score first (see the module docstring), as starts for ICP."""
    c = center[:3, 3]
    frame = np.asarray(frame, dtype=np.float64)
    reach = float(np.max(np.linalg.norm(frame[:, :2], axis=1))) if len(frame) else 0.0
    n = sfft.next_fast_len(int(np.ceil(2 * (reach + radius_m) / cell_m)) + 4, real=True)
    rel = np.asarray(map_points, dtype=np.float64) - c
    rel = rel[np.all(np.abs(rel[:, :2]) < n * cell_m / 2, axis=1)]
    if len(rel) == 0 or len(frame) == 0:
        return []
    z0 = min(float(rel[:, 2].min()), float(frame[:, 2].min())) - slab_m
    n_slabs = int(np.ceil((max(float(rel[:, 2].max()), float(frame[:, 2].max())) + slab_m - z0) / slab_m)) + 1
    occupied = slab_counts(rel, np.eye(3), cell_m, slab_m, n, n_slabs, z0) > 0
    # returns may land a cell or a slab beside the map's own (noise, the heading step): dilated;
    # free space counts only cells the map itself occupies
    f_hit = sfft.rfft2(binary_dilation(occupied, np.ones((3, 3, 3), bool)).astype(np.float32), axes=(1, 2), workers=-1)
    f_free = sfft.rfft2(occupied.astype(np.float32), axes=(1, 2), workers=-1)
    free = ray_samples(frame, cell_m, 2 * cell_m)[0]
    if max_heading_deg >= 180.0:
        heads = np.arange(0.0, 360.0, heading_step_deg)
    else:
        heads = np.arange(-max_heading_deg, max_heading_deg + 1e-9, heading_step_deg)
    r = int(radius_m / cell_m)
    ii, jj = np.meshgrid(np.arange(-r, r + 1), np.arange(-r, r + 1), indexing="ij")
    outside = ii ** 2 + jj ** 2 > r * r
    scores = np.empty((len(heads), 2 * r + 1, 2 * r + 1), dtype=np.float32)
    for a, h in enumerate(heads):
        R = yawed(center, float(h))[:3, :3]
        S = slab_counts(frame, R, cell_m, slab_m, n, n_slabs, z0)
        X = (f_hit * np.conj(sfft.rfft2(S, axes=(1, 2), workers=-1))).sum(axis=0) / max(float(S.sum()), 1.0)
        if len(free) and free_weight > 0:
            F = slab_counts(free, R, cell_m, slab_m, n, n_slabs, z0)
            X -= free_weight * (f_free * np.conj(sfft.rfft2(F, axes=(1, 2), workers=-1))).sum(axis=0) / max(
                float(F.sum()), 1.0)
        C = sfft.irfft2(X, s=(n, n), workers=-1)  # C[d] = Σ_x map(x + d) · frame(x), d wraps
        C = np.roll(C, (r, r), axis=(0, 1))[: 2 * r + 1, : 2 * r + 1]
        C[outside] = -np.inf
        scores[a] = C
    out, picked = [], []
    for flat in _cells_best_first(scores, heads):
        a, i, j = np.unravel_index(flat, scores.shape)
        if not np.isfinite(scores[a, i, j]):
            break
        if any(abs((heads[a] - heads[a2] + 180) % 360 - 180) < distinct_deg
               and np.hypot(i - i2, j - j2) * cell_m < distinct_m for a2, i2, j2 in picked):
            continue
        picked.append((a, i, j))
        T = yawed(center, float(heads[a]))
        T[:3, 3] = c + np.array([(i - r) * cell_m, (j - r) * cell_m, 0.0])
        out.append((float(scores[a, i, j]), T))
        if len(out) >= candidates:
            break
    return out


def _cells_best_first(scores: np.ndarray, heads: np.ndarray, block: int = 4096):
    """Flat indices of the (heading, x, y) `scores` from the highest down; equal scores (the
    dilated hit term saturates) least moved first: nearest `center`'s position, then heading.
    The first `block` come from a partial sort (the distinct-peak pick usually stops there, and a
    rejoin's volume holds millions of cells), the rest from a full sort only if the pick goes on."""
    flat = -scores.ravel()
    r = (scores.shape[1] - 1) // 2

    def ordered(ix: np.ndarray) -> np.ndarray:
        a, i, j = np.unravel_index(ix, scores.shape)
        turn = np.abs((np.asarray(heads)[a] + 180.0) % 360.0 - 180.0)
        return ix[np.lexsort((turn, (i - r) ** 2 + (j - r) ** 2, flat[ix]))]

    k = min(block, flat.size)
    head = ordered(np.argpartition(flat, k - 1)[:k] if k < flat.size else np.arange(flat.size))
    yield from head.tolist()
    if k < flat.size:
        rest = np.ones(flat.size, bool)
        rest[head] = False
        yield from ordered(np.flatnonzero(rest)).tolist()
