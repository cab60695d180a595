"""Residuals of eq. 13 and their linearisation into normal-equation blocks (step 3).

For a matched raw point p (angle θ) of station s and its reference partner q with normal m:

* point-to-point (the paper, eq. 2/13): r = Ψʳ(T_s, plane, axis; p, θ) − q ∈ R³
* point-to-plane: r = mᵀ(Ψʳ(...) − q) ∈ R

IRLS weights of a robust kernel multiply each residual. A station contributes the blocks
H_cc (c×c), H_cs (c×6), c = 7 + 2K,, H_ss (6×6) and gradients g_c, g_s of JᵀWJ and JᵀWr.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from toolkit.calibration import robust
from toolkit.calibration.parameters import MirrorParams
from toolkit.geometry.mirror import harmonic_basis, project_jacobians
from toolkit.geometry.se3 import transform_points


@dataclass
class StationBlocks:
    """One station's contribution to the normal equations (eq. 13 linearised)."""

    H_cc: np.ndarray
    H_cs: np.ndarray
    H_ss: np.ndarray
    g_c: np.ndarray
    g_s: np.ndarray
    cost: float  # robust cost Σρ
    wrr: float  # Σ w·r² (for the residual variance)
    sq: float  # Σ r² (for the RMS)
    n: int  # correspondences
    n_res: int  # scalar residuals


@dataclass
class Pairs:
    """Matched raw rows of one station and their reference partners."""

    raw: np.ndarray  # (K,3)
    theta: np.ndarray  # (K,)
    target: np.ndarray  # (K,3)
    normal: np.ndarray | None  # (K,3) for point-to-plane


def residuals(pairs: Pairs, params: MirrorParams, pose: np.ndarray, model: str) -> np.ndarray:
    """Residual vectors (K,3) or scalars (K,) at the given parameters (no Jacobians)."""
    W = transform_points(pose, params.project(pairs.raw, pairs.theta, model))
    diff = W - pairs.target
    if pairs.normal is None:
        return diff
    return np.einsum("ij,ij->i", diff, pairs.normal)


def residual_norms(r: np.ndarray) -> np.ndarray:
    """Per-correspondence residual magnitude."""
    return np.linalg.norm(r, axis=1) if r.ndim == 2 else np.abs(r)


def robust_cost(pairs: Pairs, params: MirrorParams, pose: np.ndarray, model: str,
                kernel: str, scale: float) -> float:
    """Σρ(|r|) at the given parameters: what an LM trial step must decrease."""
    r = residual_norms(residuals(pairs, params, pose, model))
    return float(robust.cost(r, kernel, scale).sum())


def linearise(pairs: Pairs, params: MirrorParams, pose: np.ndarray, model: str,
              kernel: str, scale: float) -> StationBlocks:
    """Weighted normal-equation blocks of one station (Gauss-Newton on eq. 13)."""
    jac = project_jacobians(pairs.raw, params.angle(pairs.theta), params.plane, params.axis, pose, model)
    d_harm = None
    if params.n_harmonics:  # dθ/d(a_k, b_k) = (cos k·r, sin k·r) on the encoder reading r
        d_harm = jac.d_theta[:, :, None] * harmonic_basis(pairs.theta, params.n_harmonics)[:, None, :]
    Jc = params.reduce_jacobians(jac.d_plane, jac.d_axis, d_harm)  # (K,3,7+2K)
    Js = jac.d_pose  # (K,3,6)
    diff = jac.points - pairs.target
    if pairs.normal is None:
        r = diff.reshape(-1)
        rn = np.linalg.norm(diff, axis=1)
        w = robust.weights(rn, kernel, scale)
        Jc2 = Jc.reshape(-1, Jc.shape[-1])
        Js2 = Js.reshape(-1, Js.shape[-1])
        wr = np.repeat(w, 3)
    else:
        m = pairs.normal
        r = np.einsum("ij,ij->i", diff, m)
        rn = np.abs(r)
        w = robust.weights(rn, kernel, scale)
        Jc2 = np.einsum("ij,ijk->ik", m, Jc)
        Js2 = np.einsum("ij,ijk->ik", m, Js)
        wr = w
    wJc = Jc2 * wr[:, None]
    wJs = Js2 * wr[:, None]
    return StationBlocks(
        H_cc=wJc.T @ Jc2, H_cs=wJc.T @ Js2, H_ss=wJs.T @ Js2,
        g_c=wJc.T @ r, g_s=wJs.T @ r,
        cost=float(robust.cost(rn, kernel, scale).sum()),
        wrr=float(np.sum(wr * r * r)), sq=float(np.sum(r * r)),
        n=len(pairs.raw), n_res=int(r.size),
    )
