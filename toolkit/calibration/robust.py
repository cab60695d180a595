"""Robust kernels as IRLS weights w(r) = ρ'(r)/r, and their costs ρ(r) (eq. 13 made robust)."""

from __future__ import annotations

import numpy as np


def weights(r: np.ndarray, kernel: str, scale: float) -> np.ndarray:
    """IRLS weights of residual norms `r` for kernel 'cauchy', 'huber' or 'none'."""
    r = np.abs(np.asarray(r, dtype=float))
    if kernel == "none":
        return np.ones_like(r)
    if kernel == "cauchy":
        return 1.0 / (1.0 + (r / scale) ** 2)
    if kernel == "huber":
        return np.where(r <= scale, 1.0, scale / np.maximum(r, 1e-300))
    raise ValueError(f"unknown robust kernel {kernel!r}")


def cost(r: np.ndarray, kernel: str, scale: float) -> np.ndarray:
    """Kernel cost ρ(r) per residual norm (½ r² for 'none')."""
    r = np.abs(np.asarray(r, dtype=float))
    if kernel == "none":
        return 0.5 * r**2
    if kernel == "cauchy":
        return 0.5 * scale**2 * np.log1p((r / scale) ** 2)
    if kernel == "huber":
        return np.where(r <= scale, 0.5 * r**2, scale * (r - 0.5 * scale))
    raise ValueError(f"unknown robust kernel {kernel!r}")
