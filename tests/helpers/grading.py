"""Grade a sync output against the synthetic truth by exact point identity (xyz in mm)."""

from __future__ import annotations

import numpy as np


def _key(xyz: np.ndarray) -> np.ndarray:
    mm = np.rint(xyz * 1000).astype(np.int64) + 40000
    return (mm[:, 0] * 80001 + mm[:, 1]) * 80001 + mm[:, 2]


def grade(out: dict, truth, mask: np.ndarray | None = None) -> dict:
    """Errors of output points vs truth; `mask` (P, 100) selects the truth points expected."""
    nonempty = np.any(truth.xyz != 0, axis=2)
    m = nonempty & truth.delivered[:, None] if mask is None else mask
    tk = _key(truth.xyz[m])
    order = np.argsort(tk)
    tk = tk[order]
    tt, ta = truth.t[m][order], truth.angle[m][order]
    xyz = np.stack([out["x"], out["y"], out["z"]], axis=1)
    k = _key(xyz)
    i = np.clip(np.searchsorted(tk, k), 0, tk.size - 1)
    found = tk[i] == k
    dt = out["t"][found] - tt[i[found]]
    da = np.angle(np.exp(1j * (out["angle"][found] - ta[i[found]])))
    ok = np.isfinite(da)
    return {
        "n_out": k.size, "n_expected": int(m.sum()), "n_found": int(found.sum()),
        "unique_found": int(np.unique(i[found]).size),
        "whole_second_errors": int(np.sum(np.abs(dt) > 0.5)),
        "time_rms_us": float(np.sqrt(np.mean(dt**2)) * 1e6) if dt.size else np.inf,
        "time_max_us": float(np.abs(dt).max() * 1e6) if dt.size else np.inf,
        "angle_rms_deg": float(np.degrees(np.sqrt(np.mean(da[ok] ** 2)))) if ok.any() else np.inf,
        "angle_p99_deg": float(np.degrees(np.percentile(np.abs(da[ok]), 99))) if ok.any() else np.inf,
        "no_angle": int((~ok).sum()),
    }
