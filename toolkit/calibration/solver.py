"""Sparse normal equations of the multi-view problem and the GN / LM step (step 4 of eq. 13).

Unknowns are ordered [calibration (7 + 2K with K encoder harmonics) | station 1 (6) | station 2 (6) | ...]. Stations do not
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
    calib_index: np.ndarray  # which of the reduced calibration unknowns are free
    n_stations: int
    n_calib: int  # size of the reduced calibration vector (7 + 2K)
    cost: float
    wrr: float
    sq: float
    n: int
    n_res: int

    @property
    def n_params(self) -> int:
        return self.H.shape[0]

    @property
    def calib_free(self) -> bool:
        return len(self.calib_index) > 0

    def split(self, delta: np.ndarray) -> tuple[np.ndarray | None, list[np.ndarray]]:
        """Split a step into (calibration part or None, per-station parts)."""
        off = len(self.calib_index)
        calib = None
        if self.calib_free:
            calib = np.zeros(self.n_calib)
            calib[self.calib_index] = delta[:off]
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


def assemble(blocks: list[StationBlocks], calib_free: bool | np.ndarray = True) -> NormalEquations:
    """Arrowhead sparse H and gradient g from per-station blocks.

    `calib_free`: True (all calibration unknowns), False (poses only, eq. 3) or a boolean
    mask (7+2K,) of the calibration unknowns to solve for.
    """
    S = len(blocks)
    nc = blocks[0].H_cc.shape[0] if blocks else N_CALIB
    if calib_free is True:
        idx = np.arange(nc)
    elif calib_free is False:
        idx = np.arange(0)
    else:
        idx = np.flatnonzero(np.asarray(calib_free, dtype=bool))
    rows: list[list] = []
    g_parts: list[np.ndarray] = []
    if len(idx):
        H_cc = sum((b.H_cc for b in blocks), np.zeros((nc, nc)))[np.ix_(idx, idx)]
        rows.append([sp.csr_matrix(H_cc)] + [sp.csr_matrix(b.H_cs[idx]) for b in blocks])
        g_parts.append(sum((b.g_c for b in blocks), np.zeros(nc))[idx])
    for i, b in enumerate(blocks):
        row: list = [None] * S
        row[i] = sp.csr_matrix(b.H_ss)
        rows.append(([sp.csr_matrix(b.H_cs[idx].T)] if len(idx) else []) + row)
        g_parts.append(b.g_s)
    H = sp.bmat(rows, format="csc")
    return NormalEquations(
        H=H, g=np.concatenate(g_parts), calib_index=idx, n_stations=S, n_calib=nc,
        cost=sum(b.cost for b in blocks), wrr=sum(b.wrr for b in blocks), sq=sum(b.sq for b in blocks),
        n=sum(b.n for b in blocks), n_res=sum(b.n_res for b in blocks),
    )


def solve_step(ne: NormalEquations, damping: float = 0.0) -> np.ndarray:
    """Solve (H + λ·diag(H)) δ = −g (Gauss-Newton for λ = 0, Levenberg–Marquardt otherwise)."""
    diag = ne.H.diagonal()
    floor = 1e-12 * max(float(diag.max()), 1e-12)
    # unknowns without any information (e.g. a station with no matches) get a unit diagonal
    reg = sp.diags(damping * np.maximum(diag, floor) + np.where(diag < floor, 1.0, 0.0), format="csc")
    return -splu((ne.H + reg).tocsc()).solve(ne.g)
