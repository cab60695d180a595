"""Stage ``calibrate``: multi-view calibration of mirror plane + axis + station poses (eq. 13),
then the validation stations registered with the calibration fixed (eq. 3).

The calibration job is the core's own pydantic model, `toolkit.calibration.CalibrationConfig`,
read from its YAML by `toolkit.calibration.load_config` (this stage adds only the command-line
overrides: model, residual, iteration cap). The output is either one calibration JSON
(``-o CALIB.json``: the config's model; with ``compare_models`` the comparison is recorded in
it) or a folder (``-o DIR``: ``calib_<model>.json`` for every model fitted). With
``residuals``, each fitted model also gets a table of the signed point-to-plane residuals of
every station's projected points against the TLS cloud (``residuals_<model>.parquet``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import ClassVar, Literal

import numpy as np
from pydantic import Field

from toolkit.stages._base import StageConfig, StageResult, arg_path
from toolkit.stages._runner import execute

#: Stations' points used for the residual tables (a random subset, seed 0, beyond this many).
RESIDUAL_POINTS_PER_STATION = 100_000
MODELS = ("physical", "paper")


class CalibrateConfig(StageConfig):
    """Inputs and options of ``mirrorlidar calibrate``."""

    COMMAND: ClassVar[tuple[str, ...]] = ("calibrate",)
    INPUTS: ClassVar[tuple[str, ...]] = ("calibration_config",)

    calibration_config: Path = Field(description="Calibration YAML (ground truth, stations, solver; DESIGN.md §4).")
    model: Literal["physical", "paper"] | None = Field(None, description="Mirror model (overrides the config's).")
    residual: Literal["point_to_plane", "point_to_point"] | None = Field(
        None, description="Residual (overrides the config's solver.residual).")
    iterations: int | None = Field(None, ge=1, le=10000, description="Iteration cap (overrides solver.iterations).")
    compare_models: bool = Field(False, description="Also fit the other mirror model and compare the two.")
    residuals: bool = Field(False, description="Write each model's per-point residual table.")

    def output_kind(self) -> Literal["file", "folder"]:
        return "file" if self.output is not None and Path(self.output).suffix.lower() == ".json" else "folder"

    def core_config(self):
        """The core CalibrationConfig with this config's overrides applied."""
        from toolkit.calibration import load_config

        cfg = load_config(self.calibration_config)
        updates = {k: getattr(self, k) for k in ("residual", "iterations") if getattr(self, k) is not None}
        if updates:
            cfg.solver = cfg.solver.model_copy(update=updates)
        if self.model is not None:
            cfg.model = self.model
        return cfg

    def input_files(self) -> dict[str, Path]:
        from toolkit.calibration import load_config
        from toolkit.errors import InputError

        out = super().input_files()
        try:
            cfg = load_config(self.calibration_config, check_files=False)
        except InputError:
            return out
        out["ground_truth"] = Path(cfg.ground_truth)
        for group in ("stations", "validation"):
            for s in getattr(cfg, group):
                out[f"{group}[{s.name}]"] = Path(s.log)
        return out

    def models(self, config_model: str) -> tuple[str, ...]:
        """The models fitted: the config's, and the other one when comparing."""
        return (config_model, *(m for m in MODELS if m != config_model)) if self.compare_models else (config_model,)

    def cli_args(self) -> list[str]:
        args = [arg_path(self.calibration_config)]
        for name in ("model", "residual"):
            if getattr(self, name) is not None:
                args += [f"--{name}", getattr(self, name)]
        if self.iterations is not None:
            args += ["--iterations", str(self.iterations)]
        if self.compare_models:
            args.append("--compare-models")
        if self.residuals:
            args.append("--residuals")
        return args


def validation_rms(result) -> float:
    """Pooled RMS of the validation stations of a CalibrationResult (NaN without any)."""
    vs = result.validation_stations()
    n = sum(s.n_correspondences for s in vs)
    if n == 0:
        return float("nan")
    return float(np.sqrt(sum(s.rms_m**2 * s.n_correspondences for s in vs) / n))


class CalibrateResult(StageResult):
    """The fits (one per model), their calibration files and optional residual tables."""

    CONFIG = CalibrateConfig

    def __init__(self, config: CalibrateConfig, statistics: dict, calibrations: dict, fits: dict | None = None,
                 residuals: dict | None = None) -> None:
        super().__init__(config, statistics)
        self.calibrations = calibrations  # model -> toolkit.io.calibration_file.MirrorCalibration
        self.fits = fits or {}  # model -> toolkit.calibration.CalibrationResult (when computed here)
        self.residuals = residuals or {}  # model -> pandas.DataFrame (station, residual_m)

    @property
    def model(self) -> str:
        return self.statistics["model"]

    @property
    def calibration(self):
        """The calibration of the config's model."""
        return self.calibrations[self.model]

    def is_empty(self) -> bool:
        s = self.statistics["models"][self.model]
        return not s["n_correspondences"] or not math.isfinite(s["rms_m"])

    def empty_reason(self) -> str:
        return f"{self.config.calibration_config}: the calibration matched no point to the ground truth"

    def files(self, path: Path) -> dict[str, Path]:
        """model -> calibration JSON path for an output `path` (file or folder)."""
        if self.config.output_kind() == "file":
            return {self.model: path}
        return {m: path / f"calib_{m}.json" for m in self.calibrations}

    def save(self, path) -> list[Path]:
        from toolkit.io.atomic import atomic_path
        from toolkit.io.calibration_file import save_calibration

        p = Path(path)
        written = []
        if self.config.output_kind() == "folder":
            p.mkdir(parents=True, exist_ok=True)
        for m, f in self.files(p).items():
            save_calibration(f, self.calibrations[m])
            written.append(f)
        for m, df in self.residuals.items():
            f = (p / f"residuals_{m}.parquet" if self.config.output_kind() == "folder"
                 else p.with_name(f"{p.stem}_residuals_{m}.parquet"))
            with atomic_path(f) as tmp:
                df.to_parquet(tmp)
            written.append(f)
        return written

    @classmethod
    def _load(cls, path: Path, config: StageConfig) -> CalibrateResult:
        from toolkit.io.calibration_file import load_calibration

        files = [path] if path.is_file() else sorted(path.glob("calib_*.json"))
        calibs = {c.model: c for c in map(load_calibration, files)}
        return cls(config, {}, calibs)  # type: ignore[arg-type]  # load() fills the statistics from stage.json


def station_residuals(config, calib, gt=None):
    """Signed point-to-plane residuals of every station's projected points (no-return rows
    dropped, at most `RESIDUAL_POINTS_PER_STATION` per station) against the TLS cloud: partner
    within the last (smallest) matching radius, planar neighbourhood, as the solver uses them.
    Returns (DataFrame station/residual_m, the GroundTruth used)."""
    import pandas as pd

    from toolkit.calibration.correspondences import GroundTruth, match
    from toolkit.io.clouds import read_cloud
    from toolkit.stages.projection import project_log

    solver = config.solver
    if gt is None:
        gt = GroundTruth.build(read_cloud(config.ground_truth).xyz, normal_knn=solver.normal_knn)
    frames = []
    for role, group in (("calibration", config.stations), ("validation", config.validation)):
        for s in group:
            world = project_log(s.log, calib, calib.station_pose(s.name), drop_no_return=True)
            if len(world) > RESIDUAL_POINTS_PER_STATION:
                world = world[np.random.default_rng(0).choice(len(world), RESIDUAL_POINTS_PER_STATION,
                                                              replace=False)]
            m = match(gt, world, radius_m=min(solver.radius_m), max_variation=solver.max_variation)
            r = np.einsum("ij,ij->i", world[m.query] - gt.points[m.target], m.normal)
            frames.append(pd.DataFrame({"station": f"{s.name} ({role})", "residual_m": r}))
    return pd.concat(frames, ignore_index=True), gt


def run_calibrate(config: CalibrateConfig, callback: Callable | None = None) -> CalibrateResult:
    """Fit the calibration (and the other model with ``compare_models``); `callback` gets every
    IterationRecord (progress lines)."""
    from toolkit.calibration import calibrate, calibrate_problem, problem_from_config

    core = config.core_config()

    def compute(out: Path | None) -> CalibrateResult:
        models = config.models(core.model)
        if len(models) == 1:
            fits = {core.model: calibrate(core, callback)}
        else:
            problem = problem_from_config(core)
            fits = {}
            for m in models:
                problem.model = m
                fits[m] = calibrate_problem(problem, core.solver, callback)
        stats = {"model": core.model, "models": {
            m: {"rms_m": r.rms_m, "n_correspondences": r.n_correspondences, "iterations": r.iterations,
                "converged": r.converged, "validation_rms_m": validation_rms(r)} for m, r in fits.items()}}
        calibs = {m: r.to_calibration() for m, r in fits.items()}
        if len(fits) > 1:
            better = min(fits, key=lambda k: fits[k].rms_m)
            stats["better"] = better
            comparison = dict(stats["models"]) | {"better": better}
            calibs[core.model] = type(calibs[core.model]).model_validate(
                calibs[core.model].model_dump() | {"model_comparison": comparison})
        residuals = {}
        if config.residuals:
            gt = None
            for m, c in calibs.items():
                residuals[m], gt = station_residuals(core, c, gt)
        return CalibrateResult(config, stats, calibs, fits, residuals)

    return execute(config, compute)
