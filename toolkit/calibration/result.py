"""Result of a calibration run: the same content as the calibration JSON (DESIGN.md §4)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from toolkit.calibration.parameters import CALIB_NAMES
from toolkit.geometry.tait_bryan import tait_bryan_from_pose
from toolkit.io.calibration_file import MirrorCalibration

if TYPE_CHECKING:  # annotations only (observability imports the solver, which imports this module)
    from toolkit.calibration.observability import Observability
    from toolkit.calibration.pose_search import InitialSearch


@dataclass
class IterationRecord:
    """One outer iteration: re-match, linearise, solve, update."""

    iteration: int
    stage: str  # "calibration" or "validation:<name>"
    radius_m: float
    cost: float
    rms_m: float
    n_correspondences: int
    step: float  # max |δ| (m, rad)
    damping: float
    accepted: bool
    seconds: float = 0.0  # wall time of this iteration (match + linearise + solve + update)

    def as_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass
class StationResult:
    """Pose (Livox → world) and fit statistics of one station."""

    name: str
    role: str  # "calibration" or "validation"
    pose: np.ndarray
    rms_m: float
    n_correspondences: int
    covariance: np.ndarray | None = None  # (6,6) of the left se(3) perturbation (v, w)
    converged: bool = True
    iterations: int = 0
    inlier_share: float | None = None  # share of decimated points within the last radius

    @property
    def pose_tait_bryan(self) -> np.ndarray:
        return tait_bryan_from_pose(self.pose)


@dataclass
class CalibrationResult:
    """Mirror plane + axis, station poses, statistics, covariance and per-iteration history."""

    model: str
    mirror_plane: np.ndarray
    axis: np.ndarray  # (py, pz, fi, ka)
    counts_per_rev: int
    stations: dict[str, StationResult]
    rms_m: float
    n_correspondences: int
    iterations: int
    converged: bool
    covariance: np.ndarray  # (8+2K,8+2K) over (a, b, c, d, py, pz, fi, ka, a1, b1, ...)
    residual: str
    robust: str
    history: list[IterationRecord] = field(default_factory=list)
    initial_azimuth_rad: float | None = None  # from the search (None: given initial used as is)
    initial_tilt_deg: float | None = None
    seconds: float = 0.0
    timings: dict[str, float] = field(default_factory=dict)  # seconds per step of eq. 13
    encoder_harmonics: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (a1, b1, ...) rad
    covariance_parameters: list[str] = field(default_factory=lambda: list(CALIB_NAMES))
    observability: Observability | None = None
    pose_searches: dict[str, InitialSearch] = field(default_factory=dict)  # "calibration" + validation names
    harmonics_effect: dict | None = None  # residual with / without the harmonics (harmonics_effect.py)

    def calibration_stations(self) -> list[StationResult]:
        return [s for s in self.stations.values() if s.role == "calibration"]

    def validation_stations(self) -> list[StationResult]:
        return [s for s in self.stations.values() if s.role == "validation"]

    def to_calibration(self) -> MirrorCalibration:
        """The calibration file model (JSON of DESIGN.md §4) with the extra statistics."""
        stations = {}
        for s in self.stations.values():
            entry: dict = {"pose_tait_bryan": [float(v) for v in s.pose_tait_bryan], "role": s.role,
                           "rms_m": float(s.rms_m), "n_correspondences": int(s.n_correspondences),
                           "converged": bool(s.converged), "iterations": int(s.iterations)}
            if s.covariance is not None:
                entry["covariance_se3"] = np.asarray(s.covariance).tolist()
            if s.inlier_share is not None:
                entry["inlier_share"] = float(s.inlier_share)
            stations[s.name] = entry
        return MirrorCalibration.model_validate({
            "model": self.model,
            "mirror_plane": [float(v) for v in self.mirror_plane],
            "axis": dict(zip(("py", "pz", "fi", "ka"), (float(v) for v in self.axis), strict=True)),
            "counts_per_rev": int(self.counts_per_rev),
            "stations": stations,
            "rms_m": float(self.rms_m),
            "n_correspondences": int(self.n_correspondences),
            "iterations": int(self.iterations),
            "covariance": np.asarray(self.covariance).tolist(),
            "covariance_parameters": list(self.covariance_parameters),
            "encoder_harmonics": [float(v) for v in self.encoder_harmonics],
            "encoder_harmonics_deg": [float(v) for v in np.degrees(self.encoder_harmonics)],
            "converged": bool(self.converged),
            "residual": self.residual,
            "robust": self.robust,
            "initial_azimuth_deg": (None if self.initial_azimuth_rad is None
                                    else float(np.rad2deg(self.initial_azimuth_rad))),
            "initial_tilt_deg": None if self.initial_tilt_deg is None else float(self.initial_tilt_deg),
            "seconds": float(self.seconds),
            "timings_s": {k: float(v) for k, v in self.timings.items()},
            "observability": None if self.observability is None else self.observability.as_dict(),
            "initial_search": {k: v.as_dict() for k, v in self.pose_searches.items()} or None,
            "harmonics_effect": self.harmonics_effect,
            "history": [h.as_dict() for h in self.history],
        })
