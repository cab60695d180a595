"""The calibration file (JSON, DESIGN.md §4): load, validate, save.

Required: `model`, `mirror_plane`, `axis`; everything else optional on input and written on
output. The plane is normalised to a unit normal on load (eq. 5); a zero normal is an error.
`encoder_harmonics` (a_1, b_1, a_2, b_2, ... in radians, issue 17) corrects the encoder
reading r to the mirror angle θ = r + Σ_k (a_k cos k·r + b_k sin k·r); absent (older files)
means none. Every user of a calibration goes through `MirrorCalibration.project`, so `project`,
`map` and `reproduce` all apply them.
"""

from __future__ import annotations

import json
import math
import os
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from toolkit.constants import COUNTS_PER_REV
from toolkit.errors import InputError
from toolkit.geometry.mirror import axis_pose, encoder_angle, project
from toolkit.geometry.tait_bryan import pose_from_tait_bryan
from toolkit.io.atomic import write_json_atomic

#: Distance of the mirror plane from the rotation axis origin that a real rig can have (m).
MIRROR_DISTANCE_RANGE_M = (1e-3, 10.0)
#: A calibration JSON is a few kB (with covariance); anything far larger is not one.
MAX_CALIBRATION_BYTES = 16 << 20

class Axis(BaseModel):
    """Rotation-axis pose M_cal = TB(0, py, pz, 0, fi, ka) (px and om fixed by gauge)."""

    model_config = ConfigDict(extra="forbid")
    py: float = 0.0
    pz: float = 0.0
    fi: float = 0.0
    ka: float = 0.0

    def as_array(self) -> np.ndarray:
        return np.array([self.py, self.pz, self.fi, self.ka])


class Station(BaseModel):
    """A station pose (Tait-Bryan px, py, pz, om, fi, ka) plus optional fit statistics."""

    model_config = ConfigDict(extra="allow")
    pose_tait_bryan: list[float] = Field(min_length=6, max_length=6)

    @field_validator("pose_tait_bryan")
    @classmethod
    def _finite(cls, v: list[float]) -> list[float]:
        if not all(math.isfinite(x) for x in v):
            raise ValueError("pose values must be finite")
        return v


class MirrorCalibration(BaseModel):
    """Mirror plane + axis (+ station poses and fit statistics) of one rig."""

    model_config = ConfigDict(extra="allow")
    model: Literal["physical", "paper"]
    mirror_plane: list[float] = Field(min_length=4, max_length=4)
    axis: Axis
    counts_per_rev: int = Field(default=COUNTS_PER_REV, gt=0)
    stations: dict[str, Station] = Field(default_factory=dict)
    rms_m: float | None = None
    n_correspondences: int | None = None
    iterations: int | None = None
    covariance: list[list[float]] | None = None
    encoder_harmonics: list[float] = Field(default_factory=list)

    @field_validator("encoder_harmonics")
    @classmethod
    def _harmonic_pairs(cls, v: list[float]) -> list[float]:
        if len(v) % 2:
            raise ValueError("expected (a_k, b_k) pairs: a_1, b_1, a_2, b_2, ... (radians)")
        if not all(math.isfinite(x) for x in v):
            raise ValueError("encoder_harmonics values must be finite")
        return v

    @field_validator("mirror_plane")
    @classmethod
    def _unit_normal(cls, v: list[float]) -> list[float]:
        if not all(math.isfinite(x) for x in v):
            raise ValueError("mirror_plane values must be finite")
        norm = math.hypot(v[0], v[1], v[2])  # no overflow for huge entries (1e200 squared is inf)
        if norm < 1e-9:
            raise ValueError("mirror_plane normal (a, b, c) is zero")
        unit = list(v) if abs(norm - 1.0) < 1e-12 else [x / norm for x in v]
        if not MIRROR_DISTANCE_RANGE_M[0] <= abs(unit[3]) <= MIRROR_DISTANCE_RANGE_M[1]:
            lo, hi = MIRROR_DISTANCE_RANGE_M
            raise ValueError(f"mirror_plane passes {abs(unit[3]):.3g} m from the rotation axis origin; a mirror "
                             f"{lo * 1000:g} mm to {hi:g} m from it is expected (is d in metres?)")
        return unit

    def axis_pose(self) -> np.ndarray:
        """M_cal as a 4×4 matrix."""
        return axis_pose(self.axis.py, self.axis.pz, self.axis.fi, self.axis.ka)

    def station_pose(self, name: str) -> np.ndarray:
        """4×4 pose of a named station; InputError naming the known ones if missing."""
        if name not in self.stations:
            known = ", ".join(sorted(self.stations)) or "none"
            raise InputError(f"station {name!r} is not in the calibration (known: {known})")
        return pose_from_tait_bryan(self.stations[name].pose_tait_bryan)

    def mirror_angle(self, theta: np.ndarray) -> np.ndarray:
        """Encoder angles (the logged `angle` column) → mirror angles θ, harmonics applied."""
        return encoder_angle(theta, self.encoder_harmonics)

    def project(self, points: np.ndarray, theta: np.ndarray, pose: np.ndarray | None = None) -> np.ndarray:
        """Raw Livox points + encoder angles → 3-D points (Livox frame, or `pose` applied);
        the encoder harmonics, if any, correct the angles first."""
        P = project(points, self.mirror_angle(theta), np.asarray(self.mirror_plane), self.axis_pose(),
                    model=self.model)
        if pose is not None:
            P = P @ pose[:3, :3].T + pose[:3, 3]
        return P


def _first_error(path: os.PathLike | str, exc: ValidationError) -> InputError:
    err = exc.errors()[0]
    where = ".".join(str(p) for p in err["loc"]) or "(top level)"
    return InputError(f"{path}: field {where}: {err['msg']}")


def load_calibration(path: os.PathLike | str) -> MirrorCalibration:
    """Read and validate a calibration JSON; one-line InputError on any problem."""
    try:
        size = os.stat(path).st_size
    except FileNotFoundError:
        raise InputError(f"{path}: calibration file not found") from None
    if size > MAX_CALIBRATION_BYTES:  # outside the try below: InputError is a ValueError it would rewrap
        raise InputError(f"{path}: {size:,} bytes is not a calibration JSON (at most "
                         f"{MAX_CALIBRATION_BYTES:,} bytes expected)")
    try:
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh)
    except FileNotFoundError:
        raise InputError(f"{path}: calibration file not found") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})") from None
    except RecursionError:
        raise InputError(f"{path}: not a calibration JSON (nested too deeply)") from None
    except ValueError as exc:  # e.g. an integer of more digits than Python converts
        raise InputError(f"{path}: not a calibration JSON ({str(exc).split(';')[0]})") from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a JSON object at the top level")
    try:
        return MirrorCalibration.model_validate(data)
    except ValidationError as exc:
        raise _first_error(path, exc) from None


def save_calibration(path: os.PathLike | str, calib: MirrorCalibration) -> None:
    """Write the calibration JSON atomically."""
    write_json_atomic(path, calib.model_dump(exclude_none=True))
