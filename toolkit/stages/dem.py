"""Stage ``evaluate dem``: vertical differences cloud − DEM, cross sections, gap filling (Fig. 19–22).

Reads the cloud (with its header CRS) and the DEM through `toolkit.io`, calls
`toolkit.evaluation.dem`, writes ``dem.json``, ``differences.parquet``, the difference map and
the cross sections, and the gap-filled DEM when ``fill_gaps`` names a file (``gap_fill.json``
and its figure go into the output folder).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import ClassVar

import numpy as np
from pydantic import Field, field_validator

from toolkit.errors import InputError
from toolkit.stages._base import PositiveFinite, StageConfig, StageResult, arg_path, fmt_number
from toolkit.stages._runner import execute, extra_tmp
from toolkit.stages._tiling import TilingOptions

#: Names of the two automatic cross sections (`DEMConfig.auto_sections`).
AUTO_SECTION_NAMES = ("east-west", "north-south")


class DEMConfig(TilingOptions, StageConfig):
    """Inputs and options of ``mirrorlidar evaluate dem``."""

    COMMAND: ClassVar[tuple[str, ...]] = ("evaluate", "dem")
    INPUTS: ClassVar[tuple[str, ...]] = ("cloud", "dem")

    cloud: Path = Field(description="The system's cloud (LAS/LAZ with a CRS in the header, or any cloud + cloud_crs).")
    dem: Path = Field(description="The DEM (GeoTIFF or ASC).")
    cloud_crs: str | None = Field(None, description="CRS of the cloud (e.g. EPSG:4326) if its header has none.")
    polylines: list[str] = Field(default_factory=list,
                                 description="Cross sections 'x1,y1;x2,y2;...' in the DEM's CRS, or files of x y rows.")
    auto_sections: bool = Field(False, description="Add two cross sections through the cloud's median, east-west "
                                                   "and north-south, spanning 99 % of its extent.")
    corridor_m: PositiveFinite = Field(2.0, description="Full corridor width of the cross sections.")
    fill_gaps: Path | None = Field(None, description="Write the DEM with nodata cells filled from the cloud here.")

    @field_validator("polylines")
    @classmethod
    def _polylines(cls, v: list[str]) -> list[str]:
        for text in v:
            parse_polyline(text)
        return v

    def input_files(self) -> dict[str, Path]:
        out = super().input_files()
        for i, text in enumerate(self.polylines):
            if Path(text).is_file():
                out[f"polylines[{i}]"] = Path(text)
        return out

    def extra_outputs(self) -> dict[str, Path]:
        return {"fill_gaps": self.fill_gaps} if self.fill_gaps is not None else {}

    def cli_args(self) -> list[str]:
        args = [arg_path(self.cloud), arg_path(self.dem)]
        if self.cloud_crs is not None:
            args += ["--cloud-crs", self.cloud_crs]
        for text in self.polylines:
            args += ["--polyline", arg_path(text) if Path(text).is_file() else text]
        if self.auto_sections:
            args.append("--auto-sections")
        args += ["--corridor-m", fmt_number(self.corridor_m)]
        if self.fill_gaps is not None:
            args += ["--fill-gaps", arg_path(self.fill_gaps)]
        return args + self.tiling_args()

    def tiled(self) -> bool:
        """Tile by tile (toolkit.evaluation.tiles): asked for, or a cloud too big for memory."""
        return self.tiles_for(self.cloud)


def parse_polyline(text: str) -> np.ndarray:
    """A polyline (K, 2) from 'x1,y1;x2,y2;...' or a file of x y rows; InputError otherwise."""
    p = Path(text)
    if p.is_file():
        try:
            head = p.read_text(encoding="utf-8", errors="replace")[:200]
            a = np.loadtxt(p, delimiter="," if "," in head else None, ndmin=2)
        except ValueError as exc:
            raise InputError(f"{text}: polyline file must hold x y rows ({exc})") from None
        a = a[:, :2] if a.ndim == 2 and a.shape[1] >= 2 else np.empty((0, 2))
    else:
        try:
            a = np.array([[float(v) for v in pair.split(",")] for pair in text.replace(" ", ";").split(";") if pair])
        except ValueError:
            raise InputError(f"polyline {text!r}: expected 'x1,y1;x2,y2;...' or a file of x y rows") from None
    if a.ndim != 2 or a.shape[1] != 2 or a.shape[0] < 2:
        raise InputError(f"polyline {text!r}: needs at least two x,y vertices")
    if not np.all(np.isfinite(a)):
        raise InputError(f"polyline {text!r}: vertices must be finite numbers")
    if not np.any(np.linalg.norm(np.diff(a, axis=0), axis=1) > 0):
        raise InputError(f"polyline {text!r}: all vertices are the same point")
    return a


def auto_sections(xyz: np.ndarray) -> list[np.ndarray]:
    """Two cross sections (Figs. 20–21) through the cloud's median, east-west and north-south,
    spanning the 0.5–99.5 % percentiles of its extent (the rig's points thin out with range)."""
    lo, hi = np.percentile(xyz[:, :2], [0.5, 99.5], axis=0)
    c = np.median(xyz[:, :2], axis=0)
    return [np.array([[lo[0], c[1]], [hi[0], c[1]]]), np.array([[c[0], lo[1]], [c[0], hi[1]]])]


class DEMStageResult(StageResult):
    """dz per cloud point (NaN where excluded), statistics (``dem.json``), optional gap fill."""

    CONFIG = DEMConfig

    def __init__(self, config: DEMConfig, statistics: dict, dz: np.ndarray, core=None, gap_fill=None,
                 gap_fill_summary: dict | None = None) -> None:
        super().__init__(config, statistics)
        self.dz, self.core, self.gap_fill = dz, core, gap_fill
        self.gap_fill_summary = gap_fill_summary if gap_fill_summary is not None else (
            gap_fill.summary() if gap_fill is not None else None)

    def is_empty(self) -> bool:
        return not np.any(np.isfinite(self.dz))

    def empty_reason(self) -> str:
        return (f"{self.config.cloud}: no point of the cloud falls on valid DEM cells of {self.config.dem} "
                "(another CRS, outside the DEM, or all nodata)")

    def save(self, path) -> list[Path]:
        if self.core is None:
            raise ValueError("a loaded DEM result is saved already")
        out = Path(path)
        files = list(self.core.save(out).values())
        if self.gap_fill is not None and self.config.fill_gaps is not None:
            name = Path(self.config.fill_gaps).name
            files += list(self.gap_fill.save(out, name=name).values())
        return files

    @classmethod
    def _load(cls, path: Path, config: StageConfig) -> DEMStageResult:
        import pyarrow.parquet as pq

        stats = json.loads((path / "dem.json").read_text(encoding="utf-8"))
        dz = pq.read_table(path / "differences.parquet", columns=["dz"]).column(0).to_numpy()
        gf = path / "gap_fill.json"
        gsum = json.loads(gf.read_text(encoding="utf-8")) if gf.is_file() else None
        return cls(config, stats, np.asarray(dz, dtype=np.float64), gap_fill_summary=gsum)  # type: ignore[arg-type]


def _check_crs(config: DEMConfig, header_crs) -> object:
    """The cloud's CRS: the option, else the header; both given and different is an error."""
    if config.cloud_crs is None:
        return header_crs
    if header_crs is not None:
        from pyproj import CRS

        try:
            same = CRS.from_user_input(config.cloud_crs) == CRS.from_user_input(header_crs)
        except Exception as exc:  # pyproj's CRSError and friends: a bad CRS text is the user's
            raise InputError(f"--cloud-crs {config.cloud_crs!r}: not a CRS pyproj understands ({exc})") from None
        if not same:
            raise InputError(f"--cloud-crs {config.cloud_crs}: contradicts the CRS in {config.cloud}'s header; "
                             "drop the option or fix the file")
    return config.cloud_crs


def run_dem(config: DEMConfig) -> DEMStageResult:
    """Cloud − DEM differences, cross sections and (with ``fill_gaps``) the filled DEM."""
    from toolkit.evaluation.dem import dem_differences
    from toolkit.evaluation.dem import fill_gaps as do_fill
    from toolkit.io.dem import read_dem
    from toolkit.stages.c2c import read_points

    def compute(out: Path | None) -> DEMStageResult:
        if config.tiled():
            return tiled(out)
        c = read_points(config.cloud, "cloud")
        grid = read_dem(config.dem)
        crs = _check_crs(config, c.crs)
        lines = [parse_polyline(p) for p in config.polylines]
        names = [f"S{i + 1}" for i in range(len(lines))]
        if config.auto_sections:
            lines += auto_sections(c.xyz)
            names += list(AUTO_SECTION_NAMES)
        res = dem_differences(c.xyz, grid, cloud_crs=crs, polylines=lines, corridor_width=config.corridor_m,
                              names=names, allow_empty=config.allow_empty)
        gap = do_fill(grid, c.xyz, cloud_crs=crs) if config.fill_gaps is not None else None
        result = DEMStageResult(config, res.summary(), res.dz, res, gap)
        if out is not None and not result.is_empty():
            result.saved = result.save(out)
            if gap is not None:  # the filled DEM goes where --fill-gaps says
                staged = extra_tmp(out, config, "fill_gaps")
                produced = out / Path(config.fill_gaps).name
                if produced != staged:
                    shutil.move(produced, staged)
        return result

    def tiled(out: Path | None) -> DEMStageResult:
        from toolkit.evaluation.tiles import dem_differences_tiled
        from toolkit.io.clouds import iter_cloud_chunks

        if config.auto_sections or config.fill_gaps is not None:
            raise InputError("--auto-sections and --fill-gaps need the whole cloud in memory; they are not "
                             "available with tiled evaluation (--tile-m, --scheduler, clouds over 30 M points)")
        header = next(iter(iter_cloud_chunks(config.cloud, 1)), None)
        if header is None:
            raise InputError(f"{config.cloud}: cloud has no points")
        crs = _check_crs(config, header.crs)
        lines = [parse_polyline(p) for p in config.polylines]
        res = dem_differences_tiled(config.cloud, config.dem, cloud_crs=crs, tile_m=config.tile_m,
                                    scheduler=config.scheduler, polylines=lines, corridor_width=config.corridor_m,
                                    names=[f"S{i + 1}" for i in range(len(lines))], allow_empty=config.allow_empty)
        result = DEMStageResult(config, res.summary(), res.dz, res, None)
        if out is not None and not result.is_empty():
            result.saved = result.save(out)
        return result

    return execute(config, compute)
