"""Stage ``evaluate planes``: Table 1 — PCA planes on the reference, N(μ, σ) of both clouds.

Reads the reference and one or more system clouds (pooled, e.g. one per validation station)
through `toolkit.io.clouds`, the planar features through the one YAML loader, and calls
`toolkit.evaluation.planes`. Where each feature is observed from (it orients the normal and
gives the ``distance_m`` column) is decided here, once, for the CLI and ``reproduce`` alike:

1. a feature's own ``sensor`` in the YAML;
2. else ``sensor`` (x,y,z) when given, else the YAML's top-level ``sensor``;
3. else, with ``stations_from`` (a calibration JSON), the nearest of its stations (or of the
   ``stations`` named) to the feature's centre;
4. else none: normals face the system cloud's centroid and ``distance_m`` is NaN.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import ClassVar

import numpy as np
from pydantic import Field, model_validator

from toolkit.errors import InputError
from toolkit.stages._base import Finite, PositiveFinite, StageConfig, StageResult, arg_path, fmt_number


class PlanesConfig(StageConfig):
    """Inputs and options of ``mirrorlidar evaluate planes``."""

    COMMAND: ClassVar[tuple[str, ...]] = ("evaluate", "planes")
    INPUTS: ClassVar[tuple[str, ...]] = ("reference", "clouds", "features", "stations_from")

    reference: Path = Field(description="Reference (TLS) cloud.")
    clouds: list[Path] = Field(min_length=1, description="The system's cloud(s), same frame; several are pooled.")
    features: Path | None = Field(None, description="Planar features YAML (boxes or centre + radius).")
    auto: bool = Field(False, description="Find planar features in the reference (RANSAC + DBSCAN).")
    sensor: list[Finite] | None = Field(None, min_length=3, max_length=3,
                                        description="Observing sensor position x,y,z (features without their own).")
    stations_from: Path | None = Field(None, description="Calibration JSON: each feature is observed from the "
                                                         "nearest of its stations (when no sensor is given).")
    stations: list[str] | None = Field(None, description="With stations_from: only these stations.")
    spacing_m: PositiveFinite | None = Field(None, description="Common in-plane grid of the cumulative row.")
    auto_threshold_m: PositiveFinite = Field(0.02, description="RANSAC distance for auto.")
    auto_min_points: int = Field(500, ge=3, description="Fewest reference points of an automatic feature.")
    auto_max_planes: int = Field(10, ge=1, le=1000, description="Most automatic features.")

    @model_validator(mode="after")
    def _check(self) -> PlanesConfig:
        if (self.features is None) == (not self.auto):
            raise ValueError("give either features (--features FEATURES.yaml) or auto (--auto)")
        if self.stations is not None and self.stations_from is None:
            raise ValueError("stations (--stations) needs stations_from (--stations-from CALIB.json)")
        return self

    def cli_args(self) -> list[str]:
        args = ["--reference", arg_path(self.reference)]
        for c in self.clouds:
            args += ["--cloud", arg_path(c)]
        if self.features is not None:
            args += ["--features", arg_path(self.features)]
        if self.auto:
            args += ["--auto", "--auto-threshold-m", fmt_number(self.auto_threshold_m),
                     "--auto-min-points", str(self.auto_min_points), "--auto-max-planes", str(self.auto_max_planes)]
        if self.sensor is not None:
            args += ["--sensor", ",".join(fmt_number(float(v)) for v in self.sensor)]
        if self.stations_from is not None:
            args += ["--stations-from", arg_path(self.stations_from)]
        if self.stations is not None:
            args += ["--stations", ",".join(self.stations)]
        if self.spacing_m is not None:
            args += ["--spacing-m", fmt_number(self.spacing_m)]
        return args


class PlanesStageResult(StageResult):
    """Table 1 rows (``planes.json``/``table.csv``) and, when computed here, the full fits."""

    CONFIG = PlanesConfig

    def __init__(self, config: PlanesConfig, statistics: dict, core=None) -> None:
        super().__init__(config, statistics)
        self.core = core  # toolkit.evaluation.planes.PlanesResult

    @property
    def rows(self) -> list[dict]:
        return self.statistics["rows"]

    def is_empty(self) -> bool:
        return not any(r["n_sys"] for r in self.rows if r["feature"] != "cumulative")

    def empty_reason(self) -> str:
        return "no system point falls inside any planar feature"

    def to_markdown(self) -> str:
        if self.core is None:
            raise ValueError("a loaded result carries its tables as files (table.md)")
        return self.core.to_markdown()

    def save(self, path) -> list[Path]:
        if self.core is None:
            raise ValueError("a loaded planes result is saved already")
        return list(self.core.save(path).values())

    @classmethod
    def _load(cls, path: Path, config: StageConfig) -> PlanesStageResult:
        return cls(config, json.loads((path / "planes.json").read_text(encoding="utf-8")))  # type: ignore[arg-type]


def feature_centre(f) -> np.ndarray:
    """Centre of a feature's region (box centre, sphere centre, or support centroid)."""
    if f.center is not None:
        return np.asarray(f.center, dtype=float)
    if f.box is not None:
        return (np.asarray(f.box[:3], dtype=float) + np.asarray(f.box[3:], dtype=float)) / 2
    return np.asarray(f.support, dtype=float).mean(axis=0)


def assign_nearest_station(features: list, positions: np.ndarray) -> list:
    """Features without their own sensor get the nearest of `positions` (K,3) to their centre."""
    return [f if f.sensor is not None else dataclasses.replace(
        f, sensor=positions[int(np.argmin(np.linalg.norm(positions - feature_centre(f), axis=1)))])
        for f in features]


def station_positions(path: Path, names: list[str] | None) -> np.ndarray:
    """Positions (K,3) of the stations of a calibration JSON (all, or the ones named)."""
    from toolkit.stages.project import checked_calibration

    calib = checked_calibration(path)
    use = names if names is not None else sorted(calib.stations)
    if not use:
        raise InputError(f"{path}: the calibration holds no station poses")
    return np.array([calib.station_pose(n)[:3, 3] for n in use])


def run_planes(config: PlanesConfig) -> PlanesStageResult:
    """Table 1 of the pooled system clouds against the reference (see the module docstring)."""
    from toolkit.evaluation.planes import (
        MIN_SYSTEM_POINTS,
        detect_planar_features,
        features_from_config,
        fit_features,
        min_points_from_config,
        select_feature_points,
    )
    from toolkit.io.config_yaml import load_yaml
    from toolkit.stages._runner import execute
    from toolkit.stages.c2c import read_points

    def compute(out: Path | None) -> PlanesStageResult:
        sensor = None if config.sensor is None else np.asarray(config.sensor, dtype=float)
        min_sys = MIN_SYSTEM_POINTS
        ref = None
        if config.features is not None:
            data = load_yaml(config.features, "planar features")
            feats, yaml_sensor = features_from_config(data, str(config.features))
            min_sys = min_points_from_config(data, str(config.features))
            if sensor is None:
                sensor = yaml_sensor
        else:  # detection needs the whole reference
            ref = read_points(config.reference, "reference").xyz
            feats = detect_planar_features(ref, distance_threshold=config.auto_threshold_m,
                                           min_points=config.auto_min_points, max_planes=config.auto_max_planes)
            if not feats:
                raise InputError(f"{config.reference}: no planar feature with {config.auto_min_points} points found")
        if sensor is None and config.stations_from is not None:
            feats = assign_nearest_station(feats, station_positions(config.stations_from, config.stations))
        # The features' points only, streamed: clouds larger than memory are fine (issue 20); the
        # same points in the same order as reading the clouds whole.
        ref_sel, _, n_ref = select_feature_points([config.reference if ref is None else ref], feats)
        if n_ref[0] == 0:
            raise InputError(f"{config.reference}: reference cloud has no points")
        sys_sel, centroid, n_sys = select_feature_points(list(config.clouds), feats)
        for path, n in zip(config.clouds, n_sys, strict=True):
            if n == 0:
                raise InputError(f"{path}: system cloud has no points")
        res = fit_features(ref_sel, sys_sel, feats, centroid, sensor=sensor, spacing_m=config.spacing_m,
                           min_system_points=min_sys)
        return PlanesStageResult(config, res.summary(), res)

    return execute(config, compute)
