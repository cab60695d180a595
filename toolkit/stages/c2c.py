"""Stage ``evaluate c2c``: cloud-to-cloud distances of a compared cloud to a reference (Fig. 12, 18).

Reads both clouds through `toolkit.io.clouds`, calls `toolkit.evaluation.c2c` and writes
``c2c.json``, ``distances.parquet`` and the histogram, plus the compared cloud with a
``distance`` field when ``export`` names a file.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import ClassVar, Literal

import numpy as np
from pydantic import Field, model_validator

from toolkit.errors import InputError
from toolkit.parallel import map_threads
from toolkit.stages._base import Finite, PositiveFinite, StageConfig, StageResult, arg_path, fmt_number
from toolkit.stages._runner import execute, extra_tmp
from toolkit.stages._tiling import TilingOptions

log = logging.getLogger(__name__)

EXPORT_EXTENSIONS = (".ply", ".las", ".laz", ".pcd")


class C2CConfig(TilingOptions, StageConfig):
    """Inputs and options of ``mirrorlidar evaluate c2c``."""

    COMMAND: ClassVar[tuple[str, ...]] = ("evaluate", "c2c")
    INPUTS: ClassVar[tuple[str, ...]] = ("compared", "reference")

    compared: Path = Field(description="The cloud whose points get a distance.")
    reference: Path = Field(description="The reference cloud.")
    method: Literal["nearest", "local_plane", "m3c2"] = Field(
        "nearest", description="nearest = CloudCompare C2C; local_plane = signed distance to a k-NN plane; "
                               "m3c2 = M3C2 via py4dgeo (optional dependency).")
    max_distance_m: PositiveFinite | None = Field(None, description="Search bound; farther points get this distance.")
    normal_radius_m: PositiveFinite = Field(0.5, description="M3C2 normal radius.")
    cylinder_radius_m: PositiveFinite = Field(0.25, description="M3C2 cylinder radius.")
    neighbours: int = Field(6, ge=3, le=1000, description="k for local_plane.")
    viewpoint: list[Finite] | None = Field(None, min_length=3, max_length=3,
                                           description="local_plane: x,y,z the normals face; m3c2: orientation.")
    export: Path | None = Field(None, description="Also write the compared cloud with a distance field.")

    @model_validator(mode="after")
    def _check(self) -> C2CConfig:
        if self.export is not None and Path(self.export).suffix.lower() not in EXPORT_EXTENSIONS:
            raise ValueError(f"export {self.export}: use one of {' '.join(EXPORT_EXTENSIONS)}")
        return self

    def extra_outputs(self) -> dict[str, Path]:
        return {"export": self.export} if self.export is not None else {}

    def cli_args(self) -> list[str]:
        args = [arg_path(self.compared), arg_path(self.reference), "--method", self.method]
        if self.max_distance_m is not None:
            args += ["--max-distance-m", fmt_number(self.max_distance_m)]
        if self.method == "m3c2":
            args += ["--normal-radius-m", fmt_number(self.normal_radius_m),
                     "--cylinder-radius-m", fmt_number(self.cylinder_radius_m)]
        if self.method == "local_plane":
            args += ["--neighbours", str(self.neighbours)]
        if self.viewpoint is not None:
            args += ["--viewpoint", ",".join(fmt_number(float(v)) for v in self.viewpoint)]
        if self.export is not None:
            args += ["--export", arg_path(self.export)]
        return args + self.tiling_args()

    def tiled(self) -> bool:
        """Tile by tile (toolkit.evaluation.tiles): asked for, or a cloud too big for memory."""
        return self.tiles_for(self.compared, self.reference)


class C2CStageResult(StageResult):
    """Distances (one per compared point, in order) and their statistics (``c2c.json``)."""

    CONFIG = C2CConfig

    def __init__(self, config: C2CConfig, statistics: dict, distances: np.ndarray, core=None) -> None:
        super().__init__(config, statistics)
        self.distances = distances
        self.core = core  # toolkit.evaluation.c2c.C2CResult when computed here

    def empty_reason(self) -> str:
        return f"{self.config.compared}: no compared point has a finite distance"

    def is_empty(self) -> bool:
        return not np.any(np.isfinite(self.distances))

    def save(self, path, export=None) -> list[Path]:
        if self.core is None:
            raise ValueError("a loaded C2C result is saved already")
        # the warnings so far go into c2c.json too, which the report reads; stage.json has them once
        summary = {**self.statistics, **({"warnings": list(self.warnings)} if self.warnings else {})}
        return list(self.core.save(path, export=export, summary=summary).values())

    @classmethod
    def _load(cls, path: Path, config: StageConfig) -> C2CStageResult:
        import pyarrow.parquet as pq

        stats = json.loads((path / "c2c.json").read_text(encoding="utf-8"))
        d = pq.read_table(path / "distances.parquet", columns=["distance"]).column(0).to_numpy()
        return cls(config, stats, np.asarray(d, dtype=np.float64))  # type: ignore[arg-type]


def read_points(path: Path, what: str):
    """A cloud through `toolkit.io.clouds.read_cloud`; an empty cloud is an InputError."""
    from toolkit.io.clouds import read_cloud

    cloud = read_cloud(path)
    if len(cloud) == 0:
        raise InputError(f"{path}: {what} cloud has no points")
    return cloud


def _warn_if_disjoint(result: C2CStageResult, lo_c, hi_c, lo_r, hi_r, axes: str = "x, y, z") -> None:
    """Record (the result's warnings, saved in stage.json and c2c.json; the log) that the
    compared (`lo_c`, `hi_c`) and reference (`lo_r`, `hi_r`) clouds' bounding boxes do not meet."""
    from toolkit.evaluation.c2c import boxes_apart_m, disjoint_warning

    apart = boxes_apart_m(lo_c, hi_c, lo_r, hi_r)
    text = disjoint_warning(apart, axes)
    if text is not None:
        log.warning("c2c: %s", text)
        result.warnings.append(text)
        result.statistics["bounding_boxes_apart_m"] = apart


def run_c2c(config: C2CConfig) -> C2CStageResult:
    """C2C (or M3C2) distances of ``config.compared`` to ``config.reference``."""
    from toolkit.evaluation.c2c import c2c_distances

    def compute(out: Path | None) -> C2CStageResult:
        if config.tiled():
            return tiled(out)
        c, r = (cloud.xyz for cloud in map_threads(lambda a: read_points(*a), [(config.compared, "compared"),
                                                                           (config.reference, "reference")]))
        vp = None if config.viewpoint is None else np.asarray(config.viewpoint, dtype=np.float64)
        keep = config.export is not None
        if config.method == "m3c2":
            from toolkit.evaluation.c2c import m3c2_distances

            try:
                res = m3c2_distances(c, r, normal_radius=config.normal_radius_m,
                                     cylinder_radius=config.cylinder_radius_m,
                                     max_distance=config.max_distance_m or 1.0, orientation=vp, keep_points=keep)
            except ImportError as exc:
                raise InputError(str(exc)) from None
        else:
            res = c2c_distances(c, r, max_distance=config.max_distance_m, method=config.method,
                                k=config.neighbours, viewpoint=vp, keep_points=keep)
        result = C2CStageResult(config, res.summary(), res.distances, res)
        _warn_if_disjoint(result, np.nanmin(c, axis=0), np.nanmax(c, axis=0), np.nanmin(r, axis=0), np.nanmax(r, axis=0))
        if out is not None and not result.is_empty():
            export = extra_tmp(out, config, "export") if config.export is not None else None
            result.saved = result.save(out, export=export)
        return result

    def tiled(out: Path | None) -> C2CStageResult:
        from toolkit.evaluation.tiles import c2c_distances_tiled, source_bounds

        if config.method != "nearest":
            raise InputError(f"tiled evaluation (--tile-m, --scheduler, clouds over 30 M points) supports "
                             f"--method nearest only, not {config.method}")
        if config.export is not None:
            raise InputError("--export needs the compared cloud in memory; it is not available with tiled evaluation")
        res = c2c_distances_tiled(config.compared, config.reference, max_distance=config.max_distance_m,
                                  tile_m=config.tile_m, scheduler=config.scheduler)
        result = C2CStageResult(config, res.summary(), res.distances, res)
        bounds = [source_bounds(p) for p in (config.compared, config.reference)]
        if all(b is not None for b in bounds):  # LAS/LAZ headers: x, y only
            (bc, _), (br, _) = bounds
            _warn_if_disjoint(result, np.array(bc[:2]), np.array(bc[2:]), np.array(br[:2]), np.array(br[2:]),
                              axes="x, y")
        if out is not None and not result.is_empty():
            result.saved = result.save(out)
        return result

    return execute(config, compute)
