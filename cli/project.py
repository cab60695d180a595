"""`mirrorlidar project`: apply the mirror model (eq. 4–12) to a CSV log or a point table."""

from __future__ import annotations

import click

from cli._stage import build_config, deprecated_alias, stage_options
from cli.common import parse_floats, progress
from toolkit.stages.project import OUTPUT_EXTENSIONS, ProjectConfig, run_project


@click.command("project")
@click.argument("log", required=False, type=click.Path())
@click.option("--calibration", "calibration", type=click.Path(dir_okay=False),
              help="Calibration JSON (from `mirrorlidar calibrate`).")
@click.option("--station", help="Use this station's pose from the calibration file (world frame).")
@click.option("--pose", help="World pose as px,py,pz,om,fi,ka (metres, radians; R = Rx·Ry·Rz).")
@click.option("--min-range-m", "min_range_m", type=float, default=None,
              help="Drop points whose raw Livox range is below this (metres). Off by default.")
@deprecated_alias("--min-range", "--min-range-m", "min_range_m", type=float)
@click.option("--drop-no-return", is_flag=True, default=None,
              help="Drop rows whose raw point is (0, 0, 0), the Livox's no-return marker. Off by default.")
@stage_options(f"Output file; its extension picks the format ({' '.join(OUTPUT_EXTENSIONS)}).")
def command(log, calibration, station, pose, min_range_m, drop_no_return, output, config_file, allow_empty):
    """Turn raw Livox points + mirror angles into 3-D points with the mirror model.

    LOG is a reference CSV log (x,y,z,angle_rad,intensity,timestamp) or a point table from
    `mirrorlidar sync`. One output row per input row, in order, unless --min-range-m or
    --drop-no-return is given. Without --station/--pose the points stay in the Livox frame.

    \b
    Example:
      mirrorlidar project station1.csv --calibration calib.json --station s1 -o s1.ply
    """
    values = {"log": log, "calibration": calibration, "station": station, "min_range_m": min_range_m,
              "drop_no_return": drop_no_return, "output": output, "allow_empty": allow_empty,
              "pose": parse_floats(pose, 6, "--pose") if pose is not None else None}
    if config_file is None and (log is None or calibration is None):
        raise click.UsageError("LOG and --calibration are required (or give them in --config)")
    cfg = build_config(ProjectConfig, config_file, values, {"log": "LOG"})
    res = run_project(cfg, progress=progress)
    s = res.statistics
    click.echo(f"projected {s['count']} of {s['count_in']} points ({s['model']} model, {s['frame']}) -> {cfg.output}")
