"""`mirrorlidar project`: apply the mirror model (eq. 4–12) to a CSV log or a point table."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import click
import numpy as np

from cli.common import parse_floats, progress
from toolkit.errors import InputError
from toolkit.geometry.tait_bryan import pose_from_tait_bryan
from toolkit.io.calibration_file import MirrorCalibration, load_calibration

OUTPUT_EXTENSIONS = (".parquet", ".pcd", ".ply", ".las", ".laz", ".csv", ".xyz", ".txt", ".e57")
CHUNK_ROWS = 1_000_000


def _input_chunks(path: Path) -> tuple[Iterator[dict[str, np.ndarray]], int | None]:
    """Chunks of raw columns x y z angle (+ others) and the row count when it is known."""
    ext = path.suffix.lower()
    if not path.is_file():
        raise InputError(f"{path}: file not found")
    if ext == ".csv":
        from toolkit.io.csvlog import iter_log_chunks

        return iter_log_chunks(path, chunk_rows=CHUNK_ROWS), None
    if ext == ".parquet":
        from toolkit.io.tables import iter_table_chunks, table_num_rows

        n = table_num_rows(path)
        chunks = iter_table_chunks(path, chunk_rows=CHUNK_ROWS)
        return (_require_columns(c, path) for c in chunks), n
    raise InputError(f"{path}: LOG must be a reference CSV log (.csv) or a point table (.parquet)")


def _require_columns(chunk: dict[str, np.ndarray], path: Path) -> dict[str, np.ndarray]:
    missing = [c for c in ("x", "y", "z", "angle") if c not in chunk]
    if missing:
        raise InputError(f"{path}: point table has no column(s) {', '.join(missing)}")
    return chunk


def project_chunk(chunk: dict[str, np.ndarray], calib: MirrorCalibration, pose: np.ndarray | None,
                  min_range_m: float | None) -> dict[str, np.ndarray]:
    """Projected x y z replacing the raw ones; other columns kept; optional raw-range filter."""
    raw = np.column_stack([chunk["x"], chunk["y"], chunk["z"]])
    P = calib.project(raw, chunk["angle"], pose)
    out = {k: np.asarray(v) for k, v in chunk.items() if k not in ("x", "y", "z")}
    out["x"], out["y"], out["z"] = P[:, 0], P[:, 1], P[:, 2]
    if min_range_m is not None:
        keep = np.linalg.norm(raw, axis=1) >= min_range_m
        out = {k: v[keep] for k, v in out.items()}
    return out


def _resolve_pose(calib: MirrorCalibration, station: str | None, pose: str | None) -> np.ndarray | None:
    if station and pose:
        raise click.UsageError("give either --station or --pose, not both")
    if station:
        return calib.station_pose(station)
    if pose:
        return pose_from_tait_bryan(parse_floats(pose, 6, "--pose"))
    return None


@click.command("project")
@click.argument("log", type=click.Path(path_type=Path))
@click.option("--calibration", "calibration_path", required=True, type=click.Path(path_type=Path),
              help="Calibration JSON (from `mirrorlidar calibrate`).")
@click.option("--station", help="Use this station's pose from the calibration file (world frame).")
@click.option("--pose", help="World pose as px,py,pz,om,fi,ka (metres, radians; R = Rx·Ry·Rz).")
@click.option("--min-range", "min_range_m", type=float, default=None,
              help="Drop points whose raw Livox range is below this (metres). Off by default.")
@click.option("-o", "--output", required=True, type=click.Path(path_type=Path),
              help=f"Output file; its extension picks the format ({' '.join(OUTPUT_EXTENSIONS)}).")
def command(log: Path, calibration_path: Path, station: str | None, pose: str | None,
            min_range_m: float | None, output: Path) -> None:
    """Turn raw Livox points + mirror angles into 3-D points with the mirror model.

    LOG is a reference CSV log (x,y,z,angle_rad,intensity,timestamp) or a point table from
    `mirrorlidar sync`. One output row per input row, in order, unless --min-range is given.
    Without --station/--pose the points stay in the Livox frame.

    \b
    Example:
      mirrorlidar project station1.csv --calibration calib.json --station s1 -o s1.ply
    """
    ext = output.suffix.lower()
    if ext not in OUTPUT_EXTENSIONS:
        raise InputError(f"{output}: unknown output extension {output.suffix!r} (use one of {' '.join(OUTPUT_EXTENSIONS)})")
    calib = load_calibration(calibration_path)
    T = _resolve_pose(calib, station, pose)
    chunks, total = _input_chunks(log)
    n_in = n_out = 0
    bar = progress(chunks, desc="project", unit="chunk", total=None if total is None else -(-total // CHUNK_ROWS))
    if ext == ".parquet":
        from toolkit.io.tables import PointTableWriter

        with PointTableWriter(output, inputs={"log": log, "calibration": calibration_path}) as writer:
            for chunk in bar:
                n_in += len(chunk["x"])
                out = project_chunk(chunk, calib, T, min_range_m)
                n_out += len(out["x"])
                writer.write(out)
    else:
        from toolkit.io.clouds import write_cloud

        parts = []
        for chunk in bar:
            n_in += len(chunk["x"])
            parts.append(project_chunk(chunk, calib, T, min_range_m))
        if not parts:
            raise InputError(f"{log}: no points")
        cols = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
        xyz = np.column_stack([cols.pop("x"), cols.pop("y"), cols.pop("z")])
        n_out = len(xyz)
        write_cloud(output, xyz, cols)
    frame = f"station {station}" if station else ("given pose" if pose else "Livox frame")
    click.echo(f"projected {n_out} of {n_in} points ({calib.model} model, {frame}) -> {output}")
