"""Pose of an upright station without any initial pose (issue 17, step 0 of eq. 13).

The rig stands upright on a floor: the Livox axis points up (fi ≈ −90°) within a few degrees.
That prior splits the no-pose problem into two searches that need no feature matching:

1. **Mirror azimuth and station tilt, from the floor.** Projected with the right mirror, the
   floor a station sees is one thin plane; with the normal's azimuth 5° off it smears over
   decimetres (measured on the simulated garage: 74 % of a station's points within 5 cm of the
   floor plane at the true azimuth, 38 % at 5°, 25 % at 10°, ~5 % at 90°). The azimuth that
   makes the calibration stations' floors thinnest (all stations together: it is shared) needs
   neither the ground truth nor a pose. The floor plane also gives each station's tilt and its
   height above the floor.
2. **Position and heading, exhaustively.** The station's points above its floor, levelled,
   turned every `HEADING_STEP_DEG`, are correlated by FFT with a smoothed occupancy grid of the
   ground truth (layers above the floor): one 2-D cross-correlation per heading scores every
   horizontal position of the TLS footprint at once (the z of the station is the ground
   truth's floor plus its height). The best distinct peaks are refined by the batched ICP and
   scored by their inlier share; a runner-up within `MIN_MARGIN` of the best means the scene
   cannot tell the two apart (an `AmbiguousPoseError`, never a silent guess).

Hand-written because no library registers under this prior: FPFH + RANSAC (Open3D) ignores
that the station is upright and, in a garage whose pillars repeat, lands on a shifted bay
about two runs in three; the floor plane is found by a small Hough vote over normals within
`MAX_TILT_DEG` of the vertical (deterministic, and it cannot pick a wall or the ceiling).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy import fft, ndimage

from toolkit.calibration.correspondences import KD_WORKERS, GroundTruth
from toolkit.calibration.pose_search import batch_icp, distinct_best
from toolkit.errors import InputError
from toolkit.geometry.tait_bryan import rot_y, rot_z

log = logging.getLogger(__name__)

UPRIGHT = rot_y(-np.pi / 2)  # Livox frame -> a level frame with z up (the rig's mount: fi = −90°)
MAX_TILT_DEG = 8.0  # the floor's normal is searched within this of the station's vertical
FLOOR_BAND_M = 0.05  # floor inliers: within this of the plane (2 cm range noise, ~1 m height)
FLOOR_POINTS = 4000  # points per station for the floor fit
MIN_FLOOR_SHARE = 0.05  # a station whose floor holds fewer of its points has no floor to go by
CELL_M = 0.35  # horizontal cell of the correlation grid
LAYER_M = 0.35  # vertical layer of the grid
SMOOTH_M = 0.35  # the occupancy becomes exp(−d²/2σ²) of the distance d to an occupied cell
ABOVE_FLOOR_M = 0.25  # points this close to the floor (both clouds) are left out of the correlation
CROP_M = 12.0  # station points farther than this horizontally are left out (a heading step's lever)
KERNEL_POINTS = 6000
HEADING_STEP_DEG = 3.0
PEAKS_PER_HEADING = 4
CANDIDATES = 8  # distinct correlation peaks refined by ICP
REFINE_POINTS = 800
SCORE_POINTS = 4000  # points of which those off the floor score a refined candidate
MIN_MARGIN = 0.05  # best score − a distinct runner-up's below this: the scene is ambiguous


class AmbiguousPoseError(InputError):
    """Two distinct poses of a station fit the ground truth about equally well."""


@dataclass
class Floor:
    """A station's floor plane in its levelled frame (`UPRIGHT` applied): unit normal (z > 0),
    the station's height above it (m) and the share of its points within `FLOOR_BAND_M`."""

    normal: np.ndarray
    height_m: float
    share: float

    def levelling(self) -> np.ndarray:
        """Rotation (3,3) that turns the floor normal onto +z (the station's tilt undone)."""
        n = self.normal / np.linalg.norm(self.normal)
        v = np.cross(n, [0.0, 0.0, 1.0])
        s, c = np.linalg.norm(v), float(n[2])
        if s < 1e-12:
            return np.eye(3)
        K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]]) / s
        a = np.arctan2(s, c)
        return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K


def fit_floor(livox: np.ndarray, step_deg: float = 1.0) -> Floor:
    """The floor under an upright station: the plane below the sensor, normal within
    `MAX_TILT_DEG` of the vertical, holding most points (Hough vote over normals every
    `step_deg`, then a least-squares fit of its inliers). `livox`: (N,3) projected points in
    the Livox frame."""
    U = np.asarray(livox, dtype=float) @ UPRIGHT.T
    U = U[np.all(np.isfinite(U), axis=1)]
    if len(U) < 10:
        return Floor(np.array([0.0, 0.0, 1.0]), float("nan"), 0.0)
    low = U[U[:, 2] < -0.2]
    if len(low) < 10:
        return Floor(np.array([0.0, 0.0, 1.0]), float("nan"), 0.0)
    g = np.radians(np.arange(-MAX_TILT_DEG, MAX_TILT_DEG + 1e-9, step_deg))
    gx, gy = np.meshgrid(g, g, indexing="ij")
    N = np.column_stack([np.sin(gx.ravel()), np.sin(gy.ravel()), np.ones(gx.size)])
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    h = N @ low.T  # (normals, points): signed height along each normal
    b0 = int(np.floor(h.min() / FLOOR_BAND_M))
    bins = np.floor(h / FLOOR_BAND_M).astype(np.int64) - b0
    nb = int(bins.max()) + 2
    counts = np.bincount((np.arange(len(N))[:, None] * nb + bins).ravel(), minlength=len(N) * nb).reshape(len(N), nb)
    pair = counts[:, :-1] + counts[:, 1:]  # a plane straddles two bins: vote with neighbouring pairs
    k, b = np.unravel_index(int(np.argmax(pair)), pair.shape)
    n = N[k]
    centre = (b + b0 + 1) * FLOOR_BAND_M
    inl = low[np.abs(low @ n - centre) < 1.5 * FLOOR_BAND_M]
    for _ in range(2):  # least squares on the inliers, then the inliers of the fitted plane
        if len(inl) < 3:
            break
        c = inl.mean(axis=0)
        n = np.linalg.svd(inl - c, full_matrices=False)[2][2]
        n = n if n[2] > 0 else -n
        d = -float(n @ c)
        inl = low[np.abs(low @ n + d) < FLOOR_BAND_M]
    c = inl.mean(axis=0) if len(inl) else np.zeros(3)
    d = -float(n @ c)
    share = float(np.mean(np.abs(U @ n + d) < FLOOR_BAND_M))
    return Floor(n, d, share)  # plane n·x + d = 0 below the sensor: d is the sensor's height


def floor_azimuth(clouds: list[Callable[[float], np.ndarray]], step_deg: float = 10.0
                  ) -> tuple[float, list[Floor], np.ndarray, np.ndarray]:
    """Mirror azimuth (rad) that makes the stations' floors thinnest, their floors there, and the
    coarse grid tried (degrees) with its joint scores (mean floor share over the stations).
    `clouds[i](azimuth_rad)` projects station i's sample with the mirror at that azimuth."""

    def joint(a_deg: float, coarse: bool = False) -> tuple[float, list[Floor]]:
        # the sweep votes over normals every 2° with a third of the points (the floor's share still
        # drops 3× within 10° of azimuth), the refinement every 1° with all
        floors = [fit_floor(c(np.radians(a_deg))[:: 3 if coarse else 1], 2.0 if coarse else 1.0) for c in clouds]
        return float(np.mean([f.share for f in floors])), floors

    grid = np.arange(0.0, 360.0, step_deg)
    scores = np.array([joint(a, coarse=True)[0] for a in grid])
    best = float(grid[int(np.argmax(scores))])
    for step in (step_deg / 4.0, step_deg / 20.0):  # refine about the best: 2.5°, then 0.5°
        cand = best + np.arange(-3, 4) * step
        sc = [joint(a, coarse=step > 1.0)[0] for a in cand]
        best = float(cand[int(np.argmax(sc))])
    share, floors = joint(best)
    return float(np.radians(best) % (2 * np.pi)), floors, grid, scores


def floor_height(gt_points: np.ndarray) -> float:
    """z of the ground truth's floor: the most populated 5 cm height bin in the lower half of the
    cloud's height range (a TLS scan of a building holds far more floor than anything else low)."""
    z = np.asarray(gt_points, dtype=float)[:, 2]
    lo, hi = np.percentile(z, [0.5, 99.5])
    zz = z[(z >= lo) & (z <= 0.5 * (lo + hi))]
    edges = np.arange(lo, max(lo + 0.1, 0.5 * (lo + hi)) + 0.05, 0.05)
    counts, edges = np.histogram(zz, bins=edges)
    k = int(np.argmax(counts))
    sel = zz[(zz >= edges[k] - 0.05) & (zz <= edges[k + 1] + 0.05)]
    return float(np.median(sel))


@dataclass
class OccupancyField:
    """The ground truth above its floor as a smoothed occupancy grid, in the frequency domain
    (rfft2 of each layer, padded by the station crop so the circular correlation never wraps)."""

    origin: np.ndarray  # (x, y) of cell (0, 0)
    floor_z: float
    shape: tuple[int, int]  # padded (nx, ny)
    layers: int
    spectrum: np.ndarray  # (layers, nx, ny//2+1)

    @classmethod
    def build(cls, gt_points: np.ndarray) -> OccupancyField:
        P = np.asarray(gt_points, dtype=float)
        z0 = floor_height(P)
        rel = P[:, 2] - z0
        P = P[(rel >= ABOVE_FLOOR_M) & (rel < ABOVE_FLOOR_M + 40 * LAYER_M)]
        pad = int(np.ceil(CROP_M / CELL_M)) + 2
        lo = P[:, :2].min(axis=0) - pad * CELL_M
        ij = np.floor((P[:, :2] - lo) / CELL_M).astype(int)
        k = np.floor((P[:, 2] - z0 - ABOVE_FLOOR_M) / LAYER_M).astype(int)
        nx, ny = int(ij[:, 0].max()) + pad + 1, int(ij[:, 1].max()) + pad + 1
        nx, ny = fft.next_fast_len(nx, real=True), fft.next_fast_len(ny, real=True)
        L = int(k.max()) + 1
        occ = np.zeros((L, nx, ny), dtype=bool)
        occ[k, ij[:, 0], ij[:, 1]] = True
        d = ndimage.distance_transform_edt(~occ, sampling=(LAYER_M, CELL_M, CELL_M))
        F = np.exp(-0.5 * (d / SMOOTH_M) ** 2).astype(np.float32)
        F[:, :pad], F[:, -pad:], F[:, :, :pad], F[:, :, -pad:] = 0.0, 0.0, 0.0, 0.0
        return cls(lo, z0, (nx, ny), L, fft.rfft2(F, workers=1))

    def correlate(self, level_points: np.ndarray, height_m: float, headings_rad: np.ndarray
                  ) -> tuple[np.ndarray, int]:
        """Score (H, nx, ny) of every heading and station cell: the mean field value at the
        station's points (levelled frame, sensor at the origin, `height_m` above the floor)."""
        Q = np.asarray(level_points, dtype=float)
        zr = Q[:, 2] + height_m - ABOVE_FLOOR_M
        keep = (zr >= 0) & (zr < self.layers * LAYER_M) & (np.linalg.norm(Q[:, :2], axis=1) <= CROP_M)
        Q, zr = Q[keep], zr[keep]
        if len(Q) == 0:
            return np.zeros((len(headings_rad),) + self.shape), 0
        k = np.floor(zr / LAYER_M).astype(int)
        nx, ny = self.shape
        out = np.empty((len(headings_rad), nx, ny))
        for h, a in enumerate(headings_rad):
            c, s = np.cos(a), np.sin(a)
            x, y = c * Q[:, 0] - s * Q[:, 1], s * Q[:, 0] + c * Q[:, 1]
            i = np.rint(x / CELL_M).astype(int) % nx
            j = np.rint(y / CELL_M).astype(int) % ny
            K = np.bincount((k * nx + i) * ny + j, minlength=self.layers * nx * ny).astype(np.float32)
            K = K.reshape(self.layers, nx, ny)
            # corr[c] = Σ_u K(u) F(c + u): conj of the kernel's spectrum
            out[h] = fft.irfft2(np.sum(self.spectrum * np.conj(fft.rfft2(K, workers=1)), axis=0), s=(nx, ny),
                                workers=1)
        return out / len(Q), len(Q)


@dataclass
class UprightSearch:
    """What the no-pose search of one station tried and found (for the JSON and the screen)."""

    station: str
    floor: Floor
    peaks: np.ndarray  # (C,4): x, y, heading °, correlation score of the refined candidates
    shares: np.ndarray  # (C,) after ICP: share of the points off the floor near the ground truth
    best: int
    margin: float
    pose: np.ndarray = field(repr=False)
    alternatives: list[np.ndarray] = field(default_factory=list, repr=False)
    seconds: float = 0.0

    def as_dict(self) -> dict:
        return {"method": "upright", "floor_share": self.floor.share, "height_m": self.floor.height_m,
                "candidates": int(len(self.shares)), "peaks": self.peaks.tolist(), "shares": self.shares.tolist(),
                "best": int(self.best), "best_score": float(self.shares[self.best]), "margin": float(self.margin),
                "seconds": float(self.seconds)}


def structure_share(gt: GroundTruth, poses: np.ndarray, livox: np.ndarray, floor: Floor, radius_m: float
                    ) -> np.ndarray:
    """Share of a station's points off its floor within `radius_m` of the ground truth, per pose
    (H,). The floor matches anywhere inside the building (three quarters of a station's points
    in the simulated garage), so only the rest tells one bay from the next."""
    U = livox @ UPRIGHT.T
    Q = livox[np.all(np.isfinite(U), axis=1) & ~(np.abs(U @ floor.normal + floor.height_m) < 2 * FLOOR_BAND_M)]
    if len(Q) == 0:
        return np.zeros(len(poses))
    W = np.einsum("hij,mj->hmi", poses[:, :3, :3], Q) + poses[:, None, :3, 3]
    d, _ = gt.tree.query(W.reshape(-1, 3), k=1, distance_upper_bound=radius_m, workers=KD_WORKERS)
    return np.isfinite(d).reshape(len(poses), len(Q)).mean(axis=1)


def _peaks(score: np.ndarray, headings_deg: np.ndarray, k: int) -> list[tuple[float, int, int, int]]:
    """Up to k strongest local maxima per heading: (score, heading index, i, j)."""
    out = []
    size = max(3, int(round(1.0 / CELL_M)) * 2 + 1)
    for h in range(len(headings_deg)):
        S = score[h]
        m = (S == ndimage.maximum_filter(S, size=size)) & (S > 0)
        idx = np.flatnonzero(m)
        top = idx[np.argsort(-S.ravel()[idx])[:k]]
        out += [(float(S.ravel()[t]), h, *np.unravel_index(t, S.shape)) for t in top]
    return out


def search_upright(gt: GroundTruth, field_: OccupancyField, name: str, cloud: Callable[[np.ndarray], np.ndarray],
                   raw: np.ndarray, theta: np.ndarray, floor: Floor, radii: list[float],
                   min_margin: float = MIN_MARGIN) -> UprightSearch:
    """Pose of one upright station from nothing: correlation peaks over the footprint × headings,
    the best distinct ones refined by ICP and scored by the share of the points off the floor
    near the ground truth (`structure_share`). `cloud(rows)` projects
    the station's sample rows into the Livox frame (mirror fixed). Raises
    `AmbiguousPoseError` when a distinct runner-up scores within `min_margin` of the best."""
    t0 = time.perf_counter()
    if not floor.share >= MIN_FLOOR_SHARE:
        raise InputError(f"station {name}: no initial pose and no floor found under it (only "
                         f"{floor.share:.0%} of its points on a level plane): give pose_tait_bryan roughly")
    n = len(raw)
    P = cloud(np.arange(min(n, KERNEL_POINTS)))
    Lv = floor.levelling()
    R0 = Lv @ UPRIGHT
    Q = P @ R0.T
    headings = np.radians(np.arange(0.0, 360.0, HEADING_STEP_DEG))
    S, _ = field_.correlate(Q, floor.height_m, headings)
    peaks = sorted(_peaks(S, np.degrees(headings), PEAKS_PER_HEADING), reverse=True)
    z = field_.floor_z + floor.height_m
    cands, rows = [], []
    for sc, h, i, j in peaks:
        x, y = field_.origin + np.array([i, j]) * CELL_M  # ICP takes up the cell's rounding
        T = np.eye(4)
        T[:3, :3] = rot_z(headings[h]) @ R0
        T[:3, 3] = (x, y, z)
        cands.append(T)
        rows.append((x, y, np.degrees(headings[h]), sc))
        if len(cands) >= 20 * CANDIDATES:
            break
    C = np.stack(cands)
    keep = distinct_best(C, np.array([r[3] for r in rows]), CANDIDATES, same_m=1.5, same_deg=15.0)
    C, rows = C[keep], [rows[i] for i in keep]
    fine = cloud(np.arange(min(n, REFINE_POINTS)))
    T, _ = batch_icp(gt, fine, C, radii, iterations=6)
    sh = structure_share(gt, T, cloud(np.arange(min(n, SCORE_POINTS))), floor, radii[-1])
    order = distinct_best(T, sh, len(T))
    best = order[0]
    margin = float(sh[best] - sh[order[1]]) if len(order) > 1 else float(sh[best])
    out = UprightSearch(name, floor, np.array(rows, dtype=float), sh, int(best), margin, T[best].copy(),
                        [T[i] for i in order[1:4]], time.perf_counter() - t0)
    log.info("station %s: upright search, %d headings × %d cells, %d candidates, best share off the floor %.3f, "
             "runner-up margin %.3f, %.2f s", name, len(headings), S[0].size, len(C), sh[best], margin, out.seconds)
    if margin < min_margin:
        b, r = T[best][:3, 3], T[order[1]][:3, 3]
        raise AmbiguousPoseError(
            f"station {name}: no initial pose and the scene is ambiguous: the best pose ({b[0]:.2f}, {b[1]:.2f}) "
            f"and a runner-up ({r[0]:.2f}, {r[1]:.2f}) fit almost equally (shares of the points off the floor {sh[best]:.3f} vs "
            f"{sh[order[1]]:.3f}, margin {margin:.3f} < {min_margin:g}); give pose_tait_bryan roughly")
    return out
