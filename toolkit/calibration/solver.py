"""Sparse normal equations of the multi-view problem and the GN / LM step (step 4 of eq. 13).

Unknowns are ordered [calibration (7) | station 1 (6) | station 2 (6) | ...]. Stations do not
see each other, so H is an arrowhead: a dense calibration row/column and 6×6 diagonal station
blocks. It is assembled with `scipy.sparse.bmat` and solved with a sparse LU (`splu`).
For pose-only registration (eq. 3) the calibration block is simply left out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

from toolkit.calibration.linearise import StationBlocks
from toolkit.calibration.parameters import N_CALIB, N_POSE


@dataclass
class NormalEquations:
    """H δ = −g in sparse form, plus the totals needed for statistics."""

    H: sp.csc_matrix
    g: np.ndarray
    calib_free: bool
    n_stations: int
    cost: float
    wrr: float
    sq: float
    n: int
    n_res: int

    @property
    def n_params(self) -> int:
        return self.H.shape[0]

    def split(self, delta: np.ndarray) -> tuple[np.ndarray | None, list[np.ndarray]]:
        """Split a step into (calibration part or None, per-station parts)."""
        off = N_CALIB if self.calib_free else 0
        calib = delta[:N_CALIB] if self.calib_free else None
        poses = [delta[off + N_POSE * i: off + N_POSE * (i + 1)] for i in range(self.n_stations)]
        return calib, poses

    def sigma2(self) -> float:
        """Residual variance Σw r² / (m − n) of the weighted problem."""
        dof = max(self.n_res - self.n_params, 1)
        return self.wrr / dof

    def covariance(self) -> np.ndarray:
        """σ²·H⁻¹ (dense; H is small): the parameter covariance of the reduced unknowns."""
        H = self.H.toarray()
        return self.sigma2() * np.linalg.pinv(H, hermitian=True)


def assemble(blocks: list[StationBlocks], calib_free: bool = True) -> NormalEquations:
    """Arrowhead sparse H and gradient g from per-station blocks."""
    S = len(blocks)
    rows: list[list] = []
    g_parts: list[np.ndarray] = []
    if calib_free:
        H_cc = sum((b.H_cc for b in blocks), np.zeros((N_CALIB, N_CALIB)))
        rows.append([sp.csr_matrix(H_cc)] + [sp.csr_matrix(b.H_cs) for b in blocks])
        g_parts.append(sum((b.g_c for b in blocks), np.zeros(N_CALIB)))
    for i, b in enumerate(blocks):
        row: list = [None] * S
        row[i] = sp.csr_matrix(b.H_ss)
        rows.append(([sp.csr_matrix(b.H_cs.T)] if calib_free else []) + row)
        g_parts.append(b.g_s)
    H = sp.bmat(rows, format="csc")
    return NormalEquations(
        H=H, g=np.concatenate(g_parts), calib_free=calib_free, n_stations=S,
        cost=sum(b.cost for b in blocks), wrr=sum(b.wrr for b in blocks), sq=sum(b.sq for b in blocks),
        n=sum(b.n for b in blocks), n_res=sum(b.n_res for b in blocks),
    )


def solve_step(ne: NormalEquations, damping: float = 0.0) -> np.ndarray:
    """Solve (H + λ·diag(H)) δ = −g (Gauss-Newton for λ = 0, Levenberg–Marquardt otherwise)."""
    diag = ne.H.diagonal()
    floor = 1e-9 * max(float(diag.max()), 1e-12)
    reg = sp.diags(damping * np.maximum(diag, floor) + floor, format="csc")
    return -splu((ne.H + reg).tocsc()).solve(ne.g)
