"""Stage ``project``: a CSV log or point table through the mirror model (eq. 4–12) into a cloud.

One output row per input row, in order, unless a filter option is given (DESIGN.md §4). The
output's extension picks the format; a Parquet output is streamed (bounded memory), the other
formats are written whole by `toolkit.io.clouds.write_cloud`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import ClassVar, Literal

import numpy as np
from pydantic import Field, model_validator

from toolkit.errors import InputError
from toolkit.io.calibration_file import MirrorCalibration, load_calibration
from toolkit.stages._base import Finite, NonNegativeFinite, StageConfig, StageResult, arg_path, fmt_number
from toolkit.stages._runner import execute
from toolkit.stages.projection import CHUNK_ROWS, iter_raw_chunks, project_chunk

OUTPUT_EXTENSIONS = (".parquet", ".pcd", ".ply", ".las", ".laz", ".csv", ".xyz", ".txt", ".e57")


class ProjectConfig(StageConfig):
    """Inputs and options of ``mirrorlidar project``."""

    COMMAND: ClassVar[tuple[str, ...]] = ("project",)
    INPUTS: ClassVar[tuple[str, ...]] = ("log", "calibration")
    OUTPUT_KIND: ClassVar[Literal["file", "folder"]] = "file"

    log: Path = Field(description="Reference CSV log or point table (.parquet) of raw Livox points + angles.")
    calibration: Path = Field(description="Calibration JSON (from `mirrorlidar calibrate`).")
    station: str | None = Field(None, description="Use this station's pose from the calibration file.")
    pose: list[Finite] | None = Field(None, min_length=6, max_length=6,
                                      description="World pose px,py,pz,om,fi,ka (metres, radians).")
    min_range_m: NonNegativeFinite | None = Field(None, description="Drop rows whose raw Livox range is below this.")
    drop_no_return: bool = Field(False, description="Drop rows whose raw point is (0, 0, 0) (Livox: no return).")

    def self_hashed(self) -> tuple[str, ...]:
        # a Parquet output's writer hashes the inputs itself (into its footer): not twice
        parquet = self.output is not None and Path(self.output).suffix.lower() == ".parquet"
        return ("log", "calibration") if parquet else ()

    @model_validator(mode="after")
    def _check(self) -> ProjectConfig:
        if self.station is not None and self.pose is not None:
            raise ValueError("give either station (--station) or pose (--pose), not both")
        if self.output is not None and Path(self.output).suffix.lower() not in OUTPUT_EXTENSIONS:
            raise ValueError(f"unknown output extension {Path(self.output).suffix!r} "
                             f"(use one of {' '.join(OUTPUT_EXTENSIONS)})")
        return self

    def cli_args(self) -> list[str]:
        args = [arg_path(self.log), "--calibration", arg_path(self.calibration)]
        if self.station is not None:
            args += ["--station", self.station]
        if self.pose is not None:
            args += ["--pose", ",".join(fmt_number(float(v)) for v in self.pose)]
        if self.min_range_m is not None:
            args += ["--min-range-m", fmt_number(float(self.min_range_m))]
        if self.drop_no_return:
            args.append("--drop-no-return")
        return args


class ProjectResult(StageResult):
    """The projected cloud (in memory when no output was asked for) and its counts."""

    CONFIG = ProjectConfig

    def __init__(self, config: ProjectConfig, statistics: dict, columns: dict[str, np.ndarray] | None = None):
        super().__init__(config, statistics)
        self.columns = columns

    @property
    def xyz(self) -> np.ndarray:
        if self.columns is None:
            raise ValueError("the projected points were streamed to the output; use ProjectResult.load(output)")
        return np.column_stack([self.columns["x"], self.columns["y"], self.columns["z"]])

    def is_empty(self) -> bool:
        return self.statistics["count"] == 0 or self.statistics["finite"] == 0

    def empty_reason(self) -> str:
        s = self.statistics
        if s["count_in"] == 0:
            return f"{self.config.log}: the log holds no points"
        if s["count"] == 0:
            return f"{self.config.log}: no point is left after the filters ({s['count_in']} read)"
        return f"{self.config.log}: every projected point is NaN (check the calibration and the angles)"

    def save(self, path) -> list[Path]:
        from toolkit.io.clouds import write_cloud

        fields = {k: v for k, v in (self.columns or {}).items() if k not in ("x", "y", "z")}
        write_cloud(path, self.xyz, fields)
        return [Path(path)]

    @classmethod
    def _load(cls, path: Path, config: StageConfig) -> ProjectResult:
        from toolkit.io.clouds import read_cloud

        c = read_cloud(path)
        cols = {k: np.asarray(v) for k, v in c.fields.items()}
        cols["x"], cols["y"], cols["z"] = c.xyz[:, 0], c.xyz[:, 1], c.xyz[:, 2]
        return cls(config, {}, cols)  # type: ignore[arg-type]


def resolve_pose(calib: MirrorCalibration, station: str | None, pose: list[float] | None) -> np.ndarray | None:
    """World <- Livox pose from a station name of the calibration or a Tait-Bryan pose."""
    from toolkit.geometry.tait_bryan import pose_from_tait_bryan

    if station is not None:
        return calib.station_pose(station)
    if pose is not None:
        return pose_from_tait_bryan(np.asarray(pose, dtype=np.float64))
    return None


def checked_calibration(path: Path) -> MirrorCalibration:
    """`load_calibration` plus a finite check of the axis (NaN there would project every point to
    NaN) and a one-line error for a binary file given as the calibration."""
    try:
        calib = load_calibration(path)
    except UnicodeDecodeError as exc:  # e.g. a PCD or GeoTIFF given as the calibration
        raise InputError(f"{path}: not a calibration JSON (binary data at byte {exc.start})") from None
    for k, v in calib.axis.model_dump().items():
        if not math.isfinite(v):
            raise InputError(f"{path}: axis.{k}: must be a finite number (got {v!r})")
    return calib


def footer_digests(table: Path) -> dict[str, str]:
    """{input role: SHA-256} that `PointTableWriter` stored in a table's footer (``input.<role>``)."""
    from toolkit.io.tables import read_table_metadata

    return {k.removeprefix("input."): v.split(" ", 1)[0]
            for k, v in read_table_metadata(table).items() if k.startswith("input.")}


def run_project(config: ProjectConfig, progress=None) -> ProjectResult:
    """Project a log: streamed into a Parquet output, else collected and written whole."""
    calib = checked_calibration(config.calibration)
    T = resolve_pose(calib, config.station, config.pose)
    frame = f"station {config.station}" if config.station else ("given pose" if config.pose else "Livox frame")

    def compute(out: Path | None) -> ProjectResult:
        chunks, total = iter_raw_chunks(config.log, CHUNK_ROWS)
        if progress is not None:
            chunks = progress(chunks, desc="project", unit="chunk",
                              total=None if total is None else -(-total // CHUNK_ROWS))
        n_in = n_out = n_fin = 0
        stats = {"model": calib.model, "frame": frame}
        if out is not None and out.suffix.lower() == ".parquet":
            from toolkit.io.tables import PointTableWriter

            with PointTableWriter(out, inputs={"log": config.log, "calibration": config.calibration}) as writer:
                for chunk in chunks:
                    n_in += len(chunk["x"])
                    pc = project_chunk(chunk, calib, T, config.min_range_m, config.drop_no_return)
                    n_out += len(pc["x"])
                    n_fin += int(np.count_nonzero(np.isfinite(pc["x"]) & np.isfinite(pc["y"]) & np.isfinite(pc["z"])))
                    writer.write(pc)
            res = ProjectResult(config, {"count_in": n_in, "count": n_out, "finite": n_fin, **stats})
            res.saved = [out]
            res.input_sha256 = footer_digests(out)
            return res
        parts = []
        for chunk in chunks:
            n_in += len(chunk["x"])
            parts.append(project_chunk(chunk, calib, T, config.min_range_m, config.drop_no_return))
        cols = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]} if parts else {}
        n_out = len(cols.get("x", ()))
        if n_out:
            n_fin = int(np.count_nonzero(np.isfinite(cols["x"]) & np.isfinite(cols["y"]) & np.isfinite(cols["z"])))
        return ProjectResult(config, {"count_in": n_in, "count": n_out, "finite": n_fin, **stats}, cols)

    return execute(config, compute)


# --------------------------------------------------------------------------- many logs (issue 20, item 3)
#: A batch's per-log output name (in OUT/<log stem>/) without its extension, and its report.
BATCH_STEM = "points"
BATCH_REPORT = "batch_project.json"


def batch_outputs(out_dir: Path, logs: list[Path], extension: str = ".parquet") -> list[Path]:
    """``out_dir/<log stem>/points<extension>`` for each log (`toolkit.stages.batch.batch_names`:
    where stems repeat, as for a batch sync's ``*/points.parquet``, the logs' folder names)."""
    from toolkit.stages import batch

    if extension.lower() not in OUTPUT_EXTENSIONS:
        raise InputError(f"unknown output format {extension!r} (use one of {' '.join(OUTPUT_EXTENSIONS)})")
    return batch.batch_outputs(out_dir, logs, BATCH_STEM + extension.lower(), "log")


def _projected(config: ProjectConfig) -> dict:
    res = run_project(config)
    s = res.statistics
    return {"points": s["count"], "points_in": s["count_in"], "finite": s["finite"], "warnings": list(res.warnings)}


def project_task(config: ProjectConfig) -> dict:
    """One log of a batch (`toolkit.stages.batch.batch_task`): `run_project` into its output; a
    failure is the log's one-line reason, and the other logs finish."""
    from toolkit.stages.batch import batch_task

    return batch_task(config, "log", config.log, _projected, blank={"points": None, "points_in": None, "finite": None})


def run_project_batch(configs: list[ProjectConfig], report: Path, *, scheduler: str | None = None,
                      workers: int | None = None):
    """Every config's log as one task (this machine's cores, or the Dask cluster at `scheduler` /
    ``$DASK_SCHEDULER_ADDRESS``) and the combined report `report` (JSON: per log status, points,
    reason, timing)."""
    from toolkit.stages.batch import run_batch

    return run_batch(project_task, configs, report, totals=("points", "points_in"), what="logs",
                     scheduler=scheduler, workers=workers)

