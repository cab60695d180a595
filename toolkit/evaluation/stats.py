"""Summary statistics of distance samples (the numbers under Table 1 and Fig. 12/18)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

DEFAULT_PERCENTILES: tuple[float, ...] = (5.0, 25.0, 50.0, 75.0, 90.0, 95.0, 99.0)
DEFAULT_THRESHOLDS_M: tuple[float, ...] = (0.01, 0.05, 0.10, 0.30)


def fixed(value: float, digits: int) -> str:
    """`value` with `digits` decimals, never a negative zero ("-0.0" for -0.00004 reads as a sign)."""
    text = f"{value:.{digits}f}"
    return text[1:] if text.startswith("-") and float(text) == 0 else text


def distance_statistics(
    values: np.ndarray,
    percentiles: Sequence[float] = DEFAULT_PERCENTILES,
    thresholds: Sequence[float] = DEFAULT_THRESHOLDS_M,
) -> dict:
    """Count, mean, std (population, as CloudCompare), median, RMS, max, percentiles and the
    share of |value| below each threshold. NaN entries are ignored (they are not counted).

    Keys follow DESIGN.md §4 (``c2c.json``): percentiles as ``{"p50": ..}``, shares as
    ``{"0.1": ..}`` keyed by the threshold in metres.
    """
    v = np.asarray(values, dtype=float).ravel()
    v = v[np.isfinite(v)]
    n = int(v.size)
    if n == 0:
        nan = float("nan")
        return {"count": 0, "mean": nan, "std": nan, "median": nan, "rms": nan, "min": nan, "max": nan,
                "percentiles": {_pkey(p): nan for p in percentiles},
                "share_below": {_tkey(t): nan for t in thresholds}}
    a = np.abs(v)
    pct = np.percentile(v, list(percentiles)) if len(percentiles) else []
    return {
        "count": n,
        "mean": float(v.mean()),
        "std": float(v.std()),
        "median": float(np.median(v)),
        "rms": float(np.sqrt(np.mean(v * v))),
        "min": float(v.min()),
        "max": float(v.max()),
        "percentiles": {_pkey(p): float(x) for p, x in zip(percentiles, pct, strict=True)},
        "share_below": {_tkey(t): float(np.count_nonzero(a < t) / n) for t in thresholds},
    }


def _pkey(p: float) -> str:
    return f"p{p:g}"


def _tkey(t: float) -> str:
    return f"{t:g}"
