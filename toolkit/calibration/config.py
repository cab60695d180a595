"""Calibration configuration (DESIGN.md §4, "Calibration config (YAML)").

One pydantic model per concern, KISS-ICP style: `SolverConfig` (correspondences, kernel,
schedule, stopping) and `CalibrationConfig` (data, model, initial values). `load_config(path)`
reads the YAML, resolves relative paths against the YAML's folder and turns every bad field
into a one-line `InputError` naming the file and the field.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from toolkit.constants import COUNTS_PER_REV, NOMINAL_TILT_DEG
from toolkit.errors import InputError


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class AxisConfig(_Strict):
    """Rotation axis M_cal = (px=0, py, pz, om=0, fi, ka) in the Livox frame (radians, metres)."""

    py: float = 0.0
    pz: float = 0.0
    fi: float = 0.0
    ka: float = 0.0


class InitialConfig(_Strict):
    """Optional initial calibration; absent means nominal design + azimuth search."""

    mirror_plane: list[float] | None = None
    axis: AxisConfig = Field(default_factory=AxisConfig)

    @field_validator("mirror_plane")
    @classmethod
    def _plane(cls, v: list[float] | None) -> list[float] | None:
        if v is None:
            return v
        if len(v) != 4:
            raise ValueError(f"expected 4 numbers [a, b, c, d], got {len(v)}")
        norm = math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2)
        if not norm > 1e-9:
            raise ValueError("normal (a, b, c) must not be zero")
        return [v[0] / norm, v[1] / norm, v[2] / norm, v[3] / norm]


class StationConfig(_Strict):
    """One static station: its CSV log and its initial pose (px, py, pz, om, fi, ka).

    The pose may be rough (position off by a metre or two, heading by any angle: it is searched)
    or absent (found against the ground truth: for an upright rig from its floor and an FFT
    correlation over the TLS footprint × headings, else by FPFH + RANSAC), issue 17.
    """

    name: str
    log: Path
    pose_tait_bryan: list[float] | None = None

    @field_validator("pose_tait_bryan")
    @classmethod
    def _pose(cls, v: list[float] | None) -> list[float] | None:
        if v is None:
            return v
        if len(v) != 6:
            raise ValueError(f"expected 6 numbers [px, py, pz, om, fi, ka], got {len(v)}")
        if not all(math.isfinite(x) for x in v):
            raise ValueError("must be finite numbers")
        return v


class SolverConfig(_Strict):
    """Correspondence schedule, residual, robust kernel and stopping rules (eq. 13)."""

    iterations: int = Field(50, ge=1, le=10000)
    radius_m: list[float] = Field(default_factory=lambda: [0.5, 0.3, 0.1])
    min_range_m: float = Field(3.0, ge=0.0)
    max_range_m: float = Field(math.inf, gt=0.0)
    voxel_m: float = Field(0.1, gt=0.0)
    residual: Literal["point_to_plane", "point_to_point"] = "point_to_plane"
    robust: Literal["cauchy", "huber", "none"] = "cauchy"
    robust_scale: float = Field(0.3, gt=0.0, description="kernel width as a fraction of the current radius")
    method: Literal["lm", "gn"] = "lm"
    initial_damping: float = Field(1e-4, ge=0.0, description="LM λ at the start (H + λ·diag H)")
    max_points_per_station: int = Field(60000, ge=100)
    rematch_tolerance_m: float = Field(0.005, ge=0.0, description="point-to-plane: re-query partners of points that moved more than this (0: always)")
    coarse_points_per_station: int = Field(8000, ge=100, description="points per station at all but the last radius")
    normal_knn: int = Field(20, ge=5, le=200)
    azimuth_step_deg: float = Field(10.0, gt=0.0, le=90.0)
    nominal_tilt_deg: float = Field(NOMINAL_TILT_DEG, gt=0.0, lt=90.0, description="mirror tilt of the design (no initial mirror)")
    nominal_distance_m: float = Field(0.15, gt=0.0, description="where the mirror crosses the optical axis")
    refine_initial: bool = Field(True, description="also refine a given initial mirror's tilt/azimuth by the NN score")
    tilt_search_deg: float = Field(4.0, ge=0.0, le=20.0, description="tilt searched ± this about the nominal (0: off)")
    search_points: int = Field(2000, ge=100)
    step_tolerance: float = Field(1e-5, gt=0.0, description="stage converged when max |step| (m, rad) is below this")
    cost_tolerance: float = Field(1e-5, gt=0.0, description="... or when the relative change of the RMS is below this")
    max_variation: float = Field(0.05, gt=0.0, le=1.0 / 3.0, description="point-to-plane: drop non-planar partners")
    seed: int = Field(0, ge=0, lt=2**63, description="random stream of the decimation and the searches (reproducible runs)")
    # issue 17: initial station poses (rough or none), observability and wrong-basin checks
    pose_search: Literal["auto", "heading", "global", "off"] = Field(
        "auto", description="auto: heading search about a given pose, global registration without one")
    heading_step_deg: float = Field(15.0, gt=0.0, le=90.0, description="heading hypotheses every this many degrees")
    heading_range_deg: float = Field(45.0, ge=0.0, le=180.0, description="headings searched ± this about the given one")
    search_radius_m: list[float] = Field(default_factory=lambda: [2.0, 1.0, 0.5, 0.25, 0.12],
                                         description="ICP radius schedule of each pose hypothesis")
    global_voxel_m: float = Field(0.5, gt=0.0, description="voxel of the FPFH + RANSAC registration (no pose)")
    global_trials: int = Field(4, ge=1, le=50, description="independent RANSAC runs (hypotheses) per station")
    min_points: int = Field(2000, ge=10, description="fewer usable points in a station is an error")
    min_angle_coverage: float = Field(0.75, ge=0.0, le=1.0, description="share of 10° mirror-angle bins a station must fill")
    min_inlier_share: float = Field(0.8, ge=0.0, le=1.0,
                                    description="below this share of points within the last radius: a wrong basin (error)")
    warn_inlier_share: float = Field(0.9, ge=0.0, le=1.0, description="below this: a warning")
    max_condition: float = Field(1e12, gt=1.0, description="scaled normal equations beyond this condition: undetermined (error)")
    warn_condition: float = Field(1e8, gt=1.0, description="... beyond this: weak (warning)")

    @field_validator("radius_m")
    @classmethod
    def _radii(cls, v: list[float]) -> list[float]:
        if not v:
            raise ValueError("needs at least one radius")
        if any(not (r > 0 and math.isfinite(r)) for r in v):
            raise ValueError("radii must be positive")
        return v

    @model_validator(mode="after")
    def _ranges(self) -> SolverConfig:
        if self.max_range_m <= self.min_range_m:
            raise ValueError("max_range_m must exceed min_range_m")
        return self


class CalibrationConfig(_Strict):
    """The whole calibration job: ground truth, model, initial values, stations, solver."""

    ground_truth: Path
    model: Literal["physical", "paper"] = "physical"
    counts_per_rev: int = Field(COUNTS_PER_REV, ge=1)
    encoder_harmonics: int | None = Field(
        None, ge=0, le=8, description="harmonics K of the encoder error (0: off; absent: 2 when the data allow)")
    initial: InitialConfig | None = None
    stations: list[StationConfig]
    validation: list[StationConfig] = Field(default_factory=list)
    solver: SolverConfig = Field(default_factory=SolverConfig)

    @model_validator(mode="after")
    def _names(self) -> CalibrationConfig:
        if not self.stations:
            raise ValueError("stations: at least one calibration station is needed")
        names = [s.name for s in self.stations + self.validation]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"station names must be unique, repeated: {', '.join(dup)}")
        return self

    def resolve(self, base: Path) -> CalibrationConfig:
        """Copy with every relative path made relative to `base`."""
        def fix(p: Path) -> Path:
            return p if p.is_absolute() else (base / p)

        out = self.model_copy(deep=True)
        out.ground_truth = fix(out.ground_truth)
        for s in out.stations + out.validation:
            s.log = fix(s.log)
        return out


def _field_name(loc: tuple) -> str:
    parts: list[str] = []
    for item in loc:
        if isinstance(item, int):
            parts[-1:] = [f"{parts[-1]}[{item}]" if parts else f"[{item}]"]
        else:
            parts.append(str(item))
    return ".".join(parts) or "(top level)"


def config_from_dict(data: object, source: str = "config") -> CalibrationConfig:
    """Validate a parsed YAML mapping; errors become one-line `InputError`s naming the field."""
    if not isinstance(data, dict):
        raise InputError(f"{source}: expected a mapping at the top level")
    try:
        return CalibrationConfig.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        msg = str(err.get("msg", "invalid")).removeprefix("Value error, ")
        raise InputError(f"{source}: field {_field_name(tuple(err.get('loc', ())))}: {msg}") from None


def load_config(path: str | Path, check_files: bool = True) -> CalibrationConfig:
    """Read a calibration YAML (DESIGN.md §4); relative paths are resolved against its folder."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"{path}: file not found") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" line {mark.line + 1}" if mark is not None else ""
        raise InputError(f"{path}:{where} invalid YAML: {getattr(exc, 'problem', exc)}") from None
    cfg = config_from_dict(data, str(path)).resolve(path.parent)
    if check_files:
        if not cfg.ground_truth.is_file():
            raise InputError(f"{path}: field ground_truth: file not found: {cfg.ground_truth}")
        for group in ("stations", "validation"):
            for i, s in enumerate(getattr(cfg, group)):
                if not s.log.is_file():
                    raise InputError(f"{path}: field {group}[{i}].log: file not found: {s.log}")
    return cfg
