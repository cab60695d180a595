"""What the data can determine, checked before and after solving eq. 13 (issue 17).

Before: every station has enough usable points and fills enough of the mirror-angle circle (a
stuck encoder fills one bin; an encoder read or unwrapped wrongly jumps backwards in time); the
ground truth has planes facing at least three independent directions (one plane cannot fix a
translation along it). After: the normal equations at the solution are not near-singular
(condition number of the Jacobi-scaled calibration block after eliminating the station poses,
with the parameters of the weakest directions named), and every station's points mostly sit
within the last correspondence radius (a wrong basin leaves many beyond it while the few inliers
show a small RMS).

Undetermined problems raise `InputError` (one line, exit 2); weak ones add a warning to the
`Observability` record, which goes into the calibration JSON.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from toolkit.calibration.correspondences import GroundTruth
from toolkit.calibration.optimise import ConvergenceError
from toolkit.errors import InputError

log = logging.getLogger(__name__)

ANGLE_BINS = 36  # 10° bins of the mirror angle
GT_SAMPLE = 5000  # ground-truth points whose normals are checked
MIN_NORMAL_EIG = 0.02  # smallest eigenvalue of the mean n·nᵀ of the ground-truth normals: error below
WARN_NORMAL_EIG = 0.05  # ... warning below
MAX_BACKWARD_SHARE = 0.2  # share of consecutive angle steps against the spin direction: error above


class WrongBasinError(ConvergenceError):
    """The solver converged, but to a wrong minimum (too few points near the ground truth)."""


@dataclass
class Observability:
    """Figures and warnings of the checks (written into the calibration JSON)."""

    stations: dict[str, dict] = field(default_factory=dict)
    ground_truth: dict = field(default_factory=dict)
    condition_number: float | None = None
    weak_directions: list[dict] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    def warn(self, msg: str) -> None:
        log.warning("%s", msg)
        self.warnings.append(msg)

    def as_dict(self) -> dict:
        return {"stations": self.stations, "ground_truth": self.ground_truth,
                "condition_number": self.condition_number, "weak_directions": self.weak_directions,
                "warnings": list(self.warnings)}


def angle_coverage(theta: np.ndarray) -> float:
    """Share of the `ANGLE_BINS` mirror-angle bins holding at least one point."""
    bins = np.floor(np.mod(theta, 2 * np.pi) / (2 * np.pi) * ANGLE_BINS).astype(np.int64)
    return float(len(np.unique(np.clip(bins, 0, ANGLE_BINS - 1)))) / ANGLE_BINS


def backward_share(theta: np.ndarray, t: np.ndarray | None) -> float:
    """Share of consecutive (in time) angle steps against the dominant spin direction.

    A spinning mirror's angle, wrapped to [0, 2π), advances by a small step between points; an
    encoder whose count is read or unwrapped wrongly (direction, counts per revolution) jumps.
    """
    th = np.asarray(theta, dtype=float)
    if t is not None:
        th = th[np.argsort(t, kind="stable")]
    if len(th) < 3:
        return 0.0
    step = (np.diff(th) + np.pi) % (2 * np.pi) - np.pi
    step = step[np.abs(step) > 1e-9]
    if len(step) == 0:
        return 0.0
    sign = np.sign(np.median(step))
    return float(np.mean(np.sign(step) != sign))


def check_station(name: str, raw: np.ndarray, theta: np.ndarray, usable: np.ndarray, t: np.ndarray | None,
                  min_points: int, min_coverage: float, report: Observability, n_harmonics: int = 0) -> None:
    """Points, angle coverage and encoder sanity of one station; InputError when undetermined."""
    n = int(usable.sum())
    cover = angle_coverage(theta[usable]) if n else 0.0
    back = backward_share(theta, t)
    report.stations[name] = {"points": int(len(raw)), "usable_points": n, "angle_coverage": cover,
                             "backward_angle_steps": back}
    if n < min_points:
        raise InputError(f"station {name}: only {n} usable points (range filter applied), at least {min_points} "
                         "needed to determine its pose")
    spread = float(np.ptp(theta[usable])) if n else 0.0
    if spread < np.radians(1.0):
        raise InputError(f"station {name}: the mirror angle never changes (spread {np.degrees(spread):.3f}°): "
                         "a stuck encoder or a log without angles")
    if back > MAX_BACKWARD_SHARE:
        raise InputError(f"station {name}: {back:.0%} of the angle steps run against the spin; the encoder "
                         "angle is read or unwrapped wrongly (direction, counts per revolution)")
    if cover < min_coverage:
        raise InputError(f"station {name}: mirror angles cover only {cover:.0%} of the circle "
                         f"(at least {min_coverage:.0%} needed); is the encoder stuck or the capture too short?")
    if cover < 1.0 and n_harmonics:
        report.warn(f"station {name}: mirror angles cover {cover:.0%} of the circle; encoder harmonics are "
                    "weakly determined")


def check_ground_truth(gt: GroundTruth, report: Observability, rng: np.random.Generator) -> None:
    """The ground truth must hold planes facing three independent directions.

    The normals of a random sample (PCA of k neighbours) give M = mean n·nᵀ; its smallest
    eigenvalue is 0 for one plane or parallel planes (a translation along them is free) and
    1/3 for normals spread evenly over all directions.
    """
    P = gt.points
    idx = rng.choice(len(P), size=min(GT_SAMPLE, len(P)), replace=False)
    normals, variation = gt.normals(idx)
    n = normals[variation <= 0.05]
    if len(n) < 10:
        raise InputError("ground truth: no planar surfaces found; point-to-plane calibration needs planes")
    ev, evec = np.linalg.eigh(n.T @ n / len(n))
    report.ground_truth = {"points": int(len(P)), "normal_eigenvalues": ev.tolist(),
                           "weakest_direction": evec[:, 0].tolist()}
    if ev[0] < MIN_NORMAL_EIG:
        raise InputError(f"ground truth: its planes face fewer than three independent directions (normal "
                         f"eigenvalues {ev[0]:.3f}, {ev[1]:.3f}, {ev[2]:.3f}); a translation along "
                         f"{np.round(evec[:, 0], 2).tolist()} is not determined")
    if ev[0] < WARN_NORMAL_EIG:
        report.warn(f"ground truth: few planes face {np.round(evec[:, 0], 2).tolist()} (normal eigenvalue "
                    f"{ev[0]:.3f}); the station positions along it are weakly determined")


def check_normal_equations(H: np.ndarray, n_calib: int, names: list[str], report: Observability,
                           max_condition: float, warn_condition: float) -> None:
    """Condition of the calibration unknowns after the station poses are eliminated (Schur
    complement of the arrowhead H), Jacobi-scaled so units do not count; the weakest directions
    are reported by the parameters that dominate them."""
    H = np.asarray(H, dtype=float)
    A, B, C = H[:n_calib, :n_calib], H[:n_calib, n_calib:], H[n_calib:, n_calib:]
    S = A - B @ np.linalg.pinv(C, hermitian=True) @ B.T if C.size else A
    d = np.sqrt(np.maximum(np.diag(S), 1e-300))
    Sn = S / d[:, None] / d[None, :]
    ev, V = np.linalg.eigh(Sn)
    cond = float(ev[-1] / max(ev[0], 1e-300))
    report.condition_number = cond
    weak = []
    for k in np.flatnonzero(ev < ev[-1] / warn_condition ** 0.5)[:3] if len(ev) else []:
        v = V[:, k]
        top = np.argsort(-np.abs(v))[:3]
        weak.append({"eigenvalue": float(ev[k]), "parameters": {names[i]: float(v[i]) for i in top}})
    report.weak_directions = weak
    what = ", ".join("+".join(w["parameters"]) for w in weak) or "-"
    if not np.isfinite(cond) or cond > max_condition:
        raise InputError(f"calibration is not determined by the data: condition number {cond:.2e} of the "
                         f"normal equations (weak: {what}); add stations or angle coverage")
    if cond > warn_condition:
        report.warn(f"calibration weakly determined: condition number {cond:.2e} (weak: {what})")


def check_inliers(name: str, share: float, radius_m: float, report: Observability, min_share: float,
                  warn_share: float) -> None:
    """A station whose points mostly miss the ground truth sits in a wrong basin."""
    report.stations.setdefault(name, {})["inlier_share"] = share
    if share < min_share:
        raise WrongBasinError(f"station {name}: only {share:.0%} of its points lie within {radius_m} m of the "
                              "ground truth after solving: a wrong minimum (check the initial pose, or give none)")
    if share < warn_share:
        report.warn(f"station {name}: only {share:.0%} of its points within {radius_m} m of the ground truth")
