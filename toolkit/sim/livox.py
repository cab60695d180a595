"""Livox Mid-40 scan pattern: two rotating wedge prisms (Risley pair) with vector Snell refraction.

The beam leaves the emitter along the Livox +X axis and crosses two wedge prisms spinning about
X. Prism 1 has a flat entry face and an inclined exit face; prism 2 an inclined entry face and a
flat exit face. Each crossing of a face is refracted with the vector form of Snell's law
    t = r·i + (r·c − sqrt(1 − r²(1 − c²)))·n,   c = −n·i,  r = n₁/n₂,
with n the unit face normal pointing back towards the incident side. The default parameters are
those of HELIOS++'s Livox Mid-40 definition (prism rates −121.5657 Hz and +77.7430 Hz, wedge
angles 18.7481° and 17.9634°, n = 1.51), which give a 38.4° circular field of view.
Points are fired at 100 000 points/s, 100 points per packet, 10 µs apart.
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np

log = logging.getLogger(__name__)

POINT_RATE_HZ = 100_000.0
POINTS_PER_PACKET = 100
POINT_PERIOD_S = 1.0 / POINT_RATE_HZ


@dataclasses.dataclass(frozen=True)
class RisleyParams:
    """Parameters of the Livox Mid-40 Risley prism pair (HELIOS++ defaults)."""

    rate1_hz: float = -121.5657
    rate2_hz: float = 77.7430
    wedge1_deg: float = 18.7481
    wedge2_deg: float = 17.9634
    refractive_index: float = 1.51
    phase1_rad: float = 0.0
    phase2_rad: float = 0.0


def refract(incident: np.ndarray, normal: np.ndarray, ratio: float) -> np.ndarray:
    """Vector Snell refraction of unit rays `incident` (N,3) at faces with unit `normal` (N,3).

    `normal` may point either way; it is flipped to face the incident side. `ratio` = n₁/n₂.
    Rays in total internal reflection come back as NaN.
    """
    c = -(incident[:, 0] * normal[:, 0] + incident[:, 1] * normal[:, 1] + incident[:, 2] * normal[:, 2])
    flip = c < 0
    nrm = np.where(flip[:, None], -normal, normal)
    c = np.abs(c)
    k = 1.0 - ratio * ratio * (1.0 - c * c)
    with np.errstate(invalid="ignore"):
        root = np.sqrt(k)
    return ratio * incident + (ratio * c - root)[:, None] * nrm


def _inclined_normal(wedge_rad: float, phi: np.ndarray) -> np.ndarray:
    """Unit normal of a wedge face tilted by `wedge_rad` from the optical axis, rotated by phi."""
    s = np.sin(wedge_rad)
    return np.column_stack([np.full_like(phi, np.cos(wedge_rad)), s * np.cos(phi), s * np.sin(phi)])


def risley_directions(t: np.ndarray, params: RisleyParams | None = None) -> np.ndarray:
    """Unit ray directions (N,3) in the Livox frame leaving the prism pair at times `t` (s)."""
    p = params or RisleyParams()
    t = np.asarray(t, dtype=np.float64)
    n_glass = p.refractive_index
    phi1 = 2.0 * np.pi * p.rate1_hz * t + p.phase1_rad
    phi2 = 2.0 * np.pi * p.rate2_hz * t + p.phase2_rad
    axis = np.zeros((t.size, 3))
    axis[:, 0] = 1.0
    ray = axis.copy()
    # prism 1: flat entry face (axial ray passes undeviated), inclined exit face
    ray = refract(ray, axis, 1.0 / n_glass)
    ray = refract(ray, _inclined_normal(np.radians(p.wedge1_deg), phi1), n_glass)
    # prism 2: inclined entry face, flat exit face
    ray = refract(ray, _inclined_normal(np.radians(p.wedge2_deg), phi2), 1.0 / n_glass)
    ray = refract(ray, axis, n_glass)
    return ray / np.linalg.norm(ray, axis=1, keepdims=True)


def point_times(seconds: float, t0: float = 0.0, rate_hz: float = POINT_RATE_HZ) -> np.ndarray:
    """Firing times of the Livox from `t0` for `seconds`, 10 µs apart (100 000 points/s)."""
    n = int(round(seconds * rate_hz))
    return t0 + np.arange(n, dtype=np.float64) / rate_hz


def off_axis_deg(directions: np.ndarray) -> np.ndarray:
    """Angle (degrees) between each direction and the Livox optical axis (+X)."""
    d = np.asarray(directions, dtype=np.float64)
    return np.degrees(np.arctan2(np.hypot(d[:, 1], d[:, 2]), d[:, 0]))


def livox_pattern(seconds: float, t0: float = 0.0, params: RisleyParams | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Times (N,) and unit directions (N,3) of the bare Livox Mid-40 for `seconds`."""
    t = point_times(seconds, t0)
    return t, risley_directions(t, params)


def ks_statistic(a_sorted: np.ndarray, b_sorted: np.ndarray) -> float:
    """Two-sample Kolmogorov–Smirnov statistic of two sorted samples (as scipy's ks_2samp)."""
    both = np.concatenate([a_sorted, b_sorted])
    fa = np.searchsorted(a_sorted, both, side="right") / a_sorted.size
    fb = np.searchsorted(b_sorted, both, side="right") / b_sorted.size
    return float(np.max(np.abs(fa - fb)))


def fit_wedge_angles(real_off_axis_deg: np.ndarray, seconds: float = 1.0,
                     params: RisleyParams | None = None, maxiter: int = 200) -> tuple[RisleyParams, float]:
    """Fit the two wedge angles (common scale and ratio) to a real off-axis-angle sample.

    Minimises the two-sample Kolmogorov–Smirnov statistic with Nelder–Mead; returns the
    fitted parameters and the KS statistic reached.
    """
    from scipy import optimize

    base = params or RisleyParams()
    t = point_times(seconds)
    real = np.sort(np.asarray(real_off_axis_deg, dtype=np.float64))

    def ks(x: np.ndarray) -> float:
        q = dataclasses.replace(base, wedge1_deg=base.wedge1_deg * x[0], wedge2_deg=base.wedge2_deg * x[1])
        return ks_statistic(np.sort(off_axis_deg(risley_directions(t, q))), real)

    res = optimize.minimize(ks, x0=np.array([1.0, 1.0]), method="Nelder-Mead",
                            options={"xatol": 1e-4, "fatol": 1e-4, "maxiter": maxiter, "initial_simplex": [[1, 1], [1.03, 1], [1, 1.03]]})
    fitted = dataclasses.replace(base, wedge1_deg=float(base.wedge1_deg * res.x[0]),
                                 wedge2_deg=float(base.wedge2_deg * res.x[1]))
    log.info("fitted wedge angles %.4f°, %.4f° (KS %.4f)", fitted.wedge1_deg, fitted.wedge2_deg, res.fun)
    return fitted, float(res.fun)
