"""Stage ``evaluate coverage``: angular coverage of the field of view against integration time,
and range statistics (paper Fig. 4 and the range discussion).

Sensors come from files (``NAME=FILE[:FOV]``: ray directions or points in the sensor frame
with a time column ``t``) or from the simulator (``simulate_seconds``: the bare Livox, the
mirror rig at ``rpm`` and a VLP-16 at its 600 RPM); range statistics from files
(``NAME=FILE[@x,y,z]``: distances of the points from x,y,z, default the origin).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import ClassVar

import numpy as np
from pydantic import Field, field_validator

from toolkit.errors import InputError
from toolkit.stages._base import PositiveFinite, StageConfig, StageResult, arg_path, fmt_number


def parse_fov(text: str):
    """A field of view: a preset (livox, rig, vlp16), cone:ax,ay,az,half_deg or band:ax,ay,az,elmin,elmax."""
    from toolkit.evaluation.coverage import LIVOX_MID40, MIRROR_RIG, VLP16, FieldOfView

    presets = {"livox": LIVOX_MID40, "rig": MIRROR_RIG, "vlp16": VLP16}
    if text in presets:
        return presets[text]
    kind, _, vals = text.partition(":")
    try:
        v = [float(x) for x in vals.split(",")]
        if kind == "cone" and len(v) == 4 and all(np.isfinite(v)):
            return FieldOfView.cone(v[:3], v[3])
        if kind == "band" and len(v) == 5 and all(np.isfinite(v)):
            return FieldOfView.band(v[:3], v[3], v[4])
    except ValueError:
        pass
    raise InputError(f"FOV {text!r}: use livox, rig, vlp16, cone:ax,ay,az,half_deg or band:ax,ay,az,elmin,elmax")


def parse_input(spec: str) -> tuple[str, Path, str]:
    """(name, file, fov text) of ``NAME=FILE[:FOV]`` (FOV defaults to NAME, a preset)."""
    name, eq, rest = spec.partition("=")
    if not eq or not name or not rest:
        raise InputError(f"--input {spec!r}: expected NAME=FILE[:FOV]")
    path, _, fov = rest.partition(":")
    parse_fov(fov or name)
    return name, Path(path), fov or name


def parse_ranges(spec: str) -> tuple[str, Path, np.ndarray]:
    """(name, file, origin) of ``NAME=FILE[@x,y,z]``."""
    name, eq, rest = spec.partition("=")
    if not eq or not name or not rest:
        raise InputError(f"--ranges {spec!r}: expected NAME=FILE[@x,y,z]")
    path, at, origin = rest.rpartition("@")
    if not at:
        return name, Path(rest), np.zeros(3)
    try:
        o = np.array([float(v) for v in origin.split(",")])
    except ValueError:
        raise InputError(f"--ranges {spec!r}: the origin after @ must be x,y,z") from None
    if o.shape != (3,) or not np.all(np.isfinite(o)):
        raise InputError(f"--ranges {spec!r}: the origin after @ must be three finite numbers x,y,z")
    return name, Path(path), o


class CoverageConfig(StageConfig):
    """Inputs and options of ``mirrorlidar evaluate coverage``."""

    COMMAND: ClassVar[tuple[str, ...]] = ("evaluate", "coverage")

    inputs: list[str] = Field(default_factory=list, description="Sensors from files: NAME=FILE[:FOV].")
    ranges: list[str] = Field(default_factory=list, description="Range statistics of files: NAME=FILE[@x,y,z].")
    simulate_seconds: PositiveFinite | None = Field(None, le=60.0, description="Simulate the bare Livox, the "
                                                    "mirror rig and the VLP-16 for this many seconds.")
    rpm: PositiveFinite = Field(100.0, le=10000.0, description="Mirror speed of the simulated rig (RPM).")
    resolution_deg: PositiveFinite = Field(0.2, le=10.0, description="Cell size (degrees).")

    @field_validator("inputs")
    @classmethod
    def _inputs(cls, v: list[str]) -> list[str]:
        for s in v:
            parse_input(s)
        return v

    @field_validator("ranges")
    @classmethod
    def _ranges(cls, v: list[str]) -> list[str]:
        for s in v:
            parse_ranges(s)
        return v

    def input_files(self) -> dict[str, Path]:
        out = {f"inputs[{name}]": p for name, p, _ in map(parse_input, self.inputs)}
        out.update({f"ranges[{name}]": p for name, p, _ in map(parse_ranges, self.ranges)})
        return out

    def cli_args(self) -> list[str]:
        args: list[str] = []
        for s in self.inputs:
            name, p, fov = parse_input(s)
            args += ["--input", f"{name}={arg_path(p)}:{fov}"]
        for s in self.ranges:
            name, p, o = parse_ranges(s)
            args += ["--ranges", f"{name}={arg_path(p)}@" + ",".join(fmt_number(float(v)) for v in o)]
        if self.simulate_seconds is not None:
            args += ["--simulate-seconds", fmt_number(self.simulate_seconds)]
        return args + ["--rpm", fmt_number(self.rpm), "--resolution-deg", fmt_number(self.resolution_deg)]


class CoverageStageResult(StageResult):
    """Per-sensor coverage summaries and range statistics (``coverage.json``)."""

    CONFIG = CoverageConfig

    def __init__(self, config: CoverageConfig, statistics: dict, core=None) -> None:
        super().__init__(config, statistics)
        self.core = core  # toolkit.evaluation.coverage.CoverageResult

    def is_empty(self) -> bool:
        return not self.statistics.get("sensors") and not self.statistics.get("ranges")

    def empty_reason(self) -> str:
        return "no sensor and no range was evaluated"

    def save(self, path) -> list[Path]:
        if self.core is None:
            raise ValueError("a loaded coverage result is saved already")
        return list(self.core.save(path).values())

    @classmethod
    def _load(cls, path: Path, config: StageConfig) -> CoverageStageResult:
        return cls(config, json.loads((path / "coverage.json").read_text(encoding="utf-8")))  # type: ignore[arg-type]


def run_coverage(config: CoverageConfig) -> CoverageStageResult:
    """Coverage curves of the simulated and given sensors, range statistics of the given files."""
    from toolkit.evaluation.coverage import SENSORS, coverage_comparison, pattern_directions
    from toolkit.io.clouds import read_cloud
    from toolkit.stages._runner import execute

    if not config.inputs and config.simulate_seconds is None and not config.ranges:
        raise InputError("give --input NAME=FILE[:FOV] (repeatable), --simulate-seconds S or --ranges NAME=FILE")

    def compute(out: Path | None) -> CoverageStageResult:
        sensors: dict = {}
        ranges: dict = {}
        if config.simulate_seconds is not None:
            for s in SENSORS:
                t, d, fov = pattern_directions(s, config.simulate_seconds, rpm=config.rpm if s == "rig" else None)
                sensors[s] = (d, t, fov)
        for spec in config.inputs:
            name, path, fov_text = parse_input(spec)
            cloud = read_cloud(path)
            if "t" not in cloud.fields:
                raise InputError(f"{path}: needs a time column 't'")
            r = np.linalg.norm(cloud.xyz, axis=1)
            ok = r > 0
            if not np.allclose(r[ok], 1.0, atol=1e-3):
                ranges[name] = r
            sensors[name] = (cloud.xyz[ok], np.asarray(cloud.fields["t"], dtype=float)[ok], parse_fov(fov_text))
        for spec in config.ranges:
            name, path, origin = parse_ranges(spec)
            xyz = read_cloud(path).xyz
            ranges[name] = np.linalg.norm(xyz - origin, axis=1)
        res = coverage_comparison(sensors, resolution_deg=config.resolution_deg, ranges=ranges)
        return CoverageStageResult(config, res.summary(), res)

    return execute(config, compute)
