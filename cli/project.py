"""`mirrorlidar project`: apply the mirror model (eq. 4–12) to a CSV log or a point table."""

from __future__ import annotations

import click

from cli._stage import build_config, deprecated_alias, stage_options
from cli.common import parse_floats, progress
from toolkit.stages.project import OUTPUT_EXTENSIONS, ProjectConfig, run_project


@click.command("project")
@click.argument("logs", nargs=-1, type=click.Path())
@click.option("--calibration", "calibration", type=click.Path(dir_okay=False),
              help="Calibration JSON (from `mirrorlidar calibrate`).")
@click.option("--station", help="Use this station's pose from the calibration file (world frame).")
@click.option("--pose", help="World pose as px,py,pz,om,fi,ka (metres, radians; R = Rx·Ry·Rz).")
@click.option("--min-range-m", "min_range_m", type=float, default=None,
              help="Drop points whose raw Livox range is below this (metres). Off by default.")
@deprecated_alias("--min-range", "--min-range-m", "min_range_m", type=float)
@click.option("--drop-no-return", is_flag=True, default=None,
              help="Drop rows whose raw point is (0, 0, 0), the Livox's no-return marker. Off by default.")
@click.option("--from-list", "list_file", type=click.Path(exists=True, dir_okay=False), default=None,
              help="Batch: a text file of logs, one per line (relative to the file; # comments).")
@click.option("--format", "batch_format", type=click.Choice(OUTPUT_EXTENSIONS), default=None,
              help="Batch: the format of each log's output OUTPUT/<log stem>/points.EXT [default .parquet].")
@click.option("--scheduler", default=None,
              help="Batch: Dask scheduler address (tcp://host:8786) to run the logs on a cluster "
                   "[default: $DASK_SCHEDULER_ADDRESS, else this machine's cores].")
@stage_options(f"Output file; its extension picks the format ({' '.join(OUTPUT_EXTENSIONS)}). "
               "A batch: an output folder.")
def command(logs, calibration, station, pose, min_range_m, drop_no_return, list_file, batch_format, scheduler,
            output, config_file, allow_empty):
    """Turn raw Livox points + mirror angles into 3-D points with the mirror model.

    LOG is a reference CSV log (x,y,z,angle_rad,intensity,timestamp) or a point table from
    `mirrorlidar sync`. One output row per input row, in order, unless --min-range-m or
    --drop-no-return is given. Without --station/--pose the points stay in the Livox frame.

    \b
    Batch: several LOGs, a quoted glob ('logs/*.csv', or a batch sync's 'synced/*/points.parquet')
    or --from-list FILE. OUTPUT is then a folder: OUTPUT/<log stem>/points.EXT (the log's folder
    name where stems repeat; + points.stage.json) and the combined report
    OUTPUT/batch_project.json; the logs run in parallel, one task each, on this machine's
    cores or the Dask cluster of --scheduler, with the same calibration and options. A failed
    log is reported with its reason and the others finish; exit code 1 if any failed.

    \b
    Example:
      mirrorlidar project station1.csv --calibration calib.json --station s1 -o s1.ply
      mirrorlidar project 'runs/*.csv' --calibration calib.json --format .laz -o projected/
    """
    from toolkit.stages.batch import is_batch

    values = {"log": logs[0] if len(logs) == 1 else None, "calibration": calibration, "station": station,
              "min_range_m": min_range_m, "drop_no_return": drop_no_return, "output": output,
              "allow_empty": allow_empty, "pose": parse_floats(pose, 6, "--pose") if pose is not None else None}
    if is_batch(logs, list_file):
        _batch(logs, list_file, batch_format or ".parquet", scheduler, values, config_file)
        return
    if batch_format is not None or scheduler is not None:
        raise click.UsageError(f"{'--format' if batch_format is not None else '--scheduler'} is for a batch "
                               "(several logs, a glob or --from-list); one log takes its format from -o")
    if config_file is None and (not logs or calibration is None):
        raise click.UsageError("LOG and --calibration are required (or give them in --config)")
    cfg = build_config(ProjectConfig, config_file, values, {"log": "LOG"})
    res = run_project(cfg, progress=progress)
    s = res.statistics
    click.echo(f"projected {s['count']} of {s['count_in']} points ({s['model']} model, {s['frame']}) -> {cfg.output}")


def _batch(logs, list_file, extension: str, scheduler, values: dict, config_file) -> None:
    """Many logs: one config each (the same calibration and flags), run in parallel, one table."""
    from pathlib import Path

    from toolkit.errors import InputError
    from toolkit.stages.batch import expand_inputs
    from toolkit.stages.project import BATCH_REPORT, batch_outputs, run_project_batch

    if values["output"] is None:
        raise click.UsageError("Missing option '-o' / '--output' (the batch's output folder).")
    out = Path(values["output"])
    if out.suffix.lower() in OUTPUT_EXTENSIONS:
        raise InputError(f"{out}: a batch writes a folder (OUTPUT/<log stem>/points{extension}); "
                         "choose the format with --format")
    if values["station"] is not None or values["pose"] is not None:
        raise InputError("--station / --pose place one log; a batch's points stay in the Livox frame "
                         "(project each station's log on its own to place it)")
    if values["calibration"] is None and config_file is None:
        raise click.UsageError("Missing option '--calibration' (the calibration JSON for every log).")
    jobs = [c for c, _ in expand_inputs(logs, list_file, "log", companion=None)]
    paths = batch_outputs(out, jobs, extension)
    # absolute paths: a Dask worker may run in another folder (or on another machine sharing them)
    configs = [build_config(ProjectConfig, config_file, dict(values, log=str(c.absolute()), output=str(o.absolute()),
                                                             calibration=None if values["calibration"] is None
                                                             else str(Path(values["calibration"]).absolute())),
                            {"log": "LOG"})
               for c, o in zip(jobs, paths, strict=True)]
    res = run_project_batch(configs, out / BATCH_REPORT, scheduler=scheduler)
    s = res.summary
    click.echo(f"Batch project: {s['logs']} logs, {s['ok']} ok, {s['failed']} failed ({s['scheduler']}, "
               f"{s['wall_time_s']:.1f} s)")
    # each log by its batch name (its output folder): `*/points.parquet` logs share a file name
    width = max(len(r["name"]) for r in res.records)
    for r in res.records:
        state = f"{r['points']} points" if r["status"] == "ok" else f"FAILED: {r['reason']}"
        click.echo(f"  {r['name']:<{width}}  {state}")
    click.echo(f"wrote {out}/<log>/points{extension} for {s['ok']} logs, {res.report}")
    if res.failed:
        click.get_current_context().exit(1)

