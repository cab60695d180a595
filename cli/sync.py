"""`mirrorlidar sync CAPTURE -o POINTS.parquet`: ingest, PPS timestamp repair, encoder angles (§4).

The synchroniser's options are generated from `toolkit.sync.SyncConfig` (its defaults and
descriptions are the single source); the stage is `toolkit.stages.sync.run_sync`. Several
captures, a glob or ``--from-list`` make a batch (`toolkit.stages.sync.run_sync_batch`).
"""

from __future__ import annotations

import click

from cli._stage import build_config, deprecated_alias, model_options, nested_values, stage_options
from cli.common import echo_table, progress, reuse_freed_memory
from toolkit.io.tables import CODECS
from toolkit.stages.sync import OPTION_NAMES, SyncStageConfig, run_sync
from toolkit.sync import SyncConfig

#: Help of the SyncConfig fields that carry no description of their own.
SYNC_HELP = {
    "method": "Whole-second reconstruction: host-time estimator (robust), or the paper's helper register.",
    "counts_per_rev": "Encoder counts per mirror revolution.",
    "encoder_rate_hz": "Nominal encoder packet rate (Hz).",
    "max_gap_s": "Points without bracketing encoder samples this close (ms) get NaN angle + a flag.",
    "smooth_window": "Encoder samples in the local quadratic fit (0 = none).",
    "count_offset": "Where within a count the angle is taken (0..1 of a count).",
    "prelock": "Packets before PPS lock (timestamp type 0): drop (exclude), or map onto controller time (fit).",
    "keep_empty": "Keep zero (no-return) points, flagged.",
    "reorder_window_s": "How far back (s) late packets are put back in order.",
    "max_livox_drift_ppm": "Largest Livox clock drift (ppm) accepted as a measurement.",
    "livox_drift_ppm": "Livox clock drift assumed until one is measured at a PPS wrap (or for bags).",
    "series_packets": "Arrival-order samples kept for the Fig. 7 timing series.",
    "max_rpm": "Mirror speeds above this (RPM) are implausible (encoder aliasing) and warned about.",
    "host_step_threshold_s": "Host-clock steps larger than this (s) are detected and undone.",
}
PREFIX = "sync__"


@click.command("sync")
@click.argument("captures", nargs=-1, type=click.Path(dir_okay=True))
@click.option("--encoder", "encoder", type=click.Path(exists=True, dir_okay=False),
              help="Encoder log (pcap or raw .enc) for LVX or bag captures (one capture; in a batch give "
                   "each capture's encoder in the --from-list file).")
@click.option("--from-list", "list_file", type=click.Path(exists=True, dir_okay=False), default=None,
              help="Batch: a text file of captures, one per line (optionally TAB and its encoder log; "
                   "relative to the file; # comments).")
@click.option("--scheduler", default=None,
              help="Batch: Dask scheduler address (tcp://host:8786) to run the captures on a cluster "
                   "[default: $DASK_SCHEDULER_ADDRESS, else this machine's cores].")
@model_options(SyncConfig, PREFIX, SYNC_HELP, OPTION_NAMES, exclude=("allow_empty",))
@click.option("--livox-port", type=int, default=None, help="UDP port of the Livox stream [default 56001].")
@click.option("--encoder-port", type=int, default=None, help="UDP port of the encoder stream [default 10001].")
@click.option("--by", type=click.Choice(["dst", "src"]), default=None,
              help="Demultiplex streams by destination or source port [default dst].")
@click.option("--compression", type=click.Choice(list(CODECS)), default=None,
              help="Parquet codec [default fast]: fast stores coordinates plain and compresses time/intensity/flags "
                   "(quickest to write); lz4 is ~30 % smaller, zstd smaller still and slowest.")
@click.option("--lvx-start-s", "lvx_start_s", type=float, default=None, help="Host time (s) of the first LVX frame.")
@deprecated_alias("--lvx-start", "--lvx-start-s", "lvx_start_s", type=float)
@click.option("--topic", default=None, help="CustomMsg topic of a bag capture.")
@stage_options("Output point table (.parquet): t x y z intensity angle flags (+ .health.json, .timing.parquet).")
def command(captures, encoder, list_file, scheduler, livox_port, encoder_port, by, compression, lvx_start_s, topic,
            output, config_file, allow_empty, **sync_options):
    """Turn a raw CAPTURE (pcap/pcapng, LVX + --encoder, or bag + --encoder) into a point table.

    Writes OUTPUT (.parquet, columns t x y z intensity angle flags; t in controller seconds,
    angle in [0, 2π) at each point's own time), OUTPUT's .health.json and .timing.parquet
    (the Fig. 7 series) and .stage.json, and prints the capture-health table.

    \b
    Batch: several CAPTUREs, a quoted glob ('runs/*.pcap') or --from-list FILE.
    OUTPUT is then a folder: OUTPUT/<capture stem>/points.parquet (+ points.health.json,
    points.timing.parquet, points.stage.json: what a single run writes) and the combined
    report OUTPUT/batch_health.json. The captures run in parallel, one task each, on this
    machine's cores or on the Dask cluster of --scheduler; the same options apply to all.
    A failed capture is reported with its reason and the others finish; exit code 1 if any
    failed.
    """
    from toolkit.errors import InputError
    from toolkit.stages.batch import is_batch
    from toolkit.sync.health import health_rows

    sync = nested_values(sync_options, PREFIX, OPTION_NAMES)
    if allow_empty:  # the synchroniser's own empty-result check (SyncConfig.allow_empty) too
        sync["allow_empty"] = True
    values = {"capture": captures[0] if len(captures) == 1 else None, "encoder": encoder, "sync": sync or None,
              "livox_port": livox_port, "encoder_port": encoder_port, "by": by, "compression": compression,
              "lvx_start_s": lvx_start_s, "topic": topic, "output": output, "allow_empty": allow_empty}
    names = {"capture": "CAPTURE"} | {f"sync.{k}": OPTION_NAMES.get(k, ("--" + k.replace("_", "-"), 1))[0]
                                      for k in SyncConfig.model_fields}
    if is_batch(captures, list_file):
        _batch(captures, list_file, scheduler, values, names, config_file)
        return
    if scheduler is not None:
        raise InputError("--scheduler runs a batch (several captures, a glob or --from-list); one capture runs here")
    cfg = build_config(SyncStageConfig, config_file, values, names)
    reuse_freed_memory()  # fewer page faults on the per-chunk arrays (see its docstring)
    res = run_sync(cfg, progress=lambda it: progress(it, desc="sync", unit="chunk"))
    echo_table(health_rows(res.health), title=f"Capture health: {cfg.capture}")
    out = cfg.output
    click.echo(f"wrote {out} ({res.statistics['points_written']} points), {out.stem}.health.json, "
               f"{out.stem}.timing.parquet")


def _batch(captures, list_file, scheduler, values: dict, names: dict, config_file) -> None:
    """Many captures: one config each (the same flags), run in parallel, a combined table."""
    from pathlib import Path

    from toolkit.errors import InputError
    from toolkit.stages.sync import BATCH_REPORT, batch_outputs, expand_captures, run_sync_batch

    if values["output"] is None:
        raise click.UsageError("Missing option '-o' / '--output' (the batch's output folder).")
    out = Path(values["output"])
    if out.suffix.lower() == ".parquet":
        raise InputError(f"{out}: a batch writes a folder (OUTPUT/<capture stem>/points.parquet), not a .parquet file")
    if values["encoder"] is not None:
        raise InputError("--encoder names one capture's encoder log; in a batch give each capture's "
                         "encoder after a TAB in the --from-list file")
    jobs = expand_captures(captures, list_file)
    paths = batch_outputs(out, [c for c, _ in jobs])
    # absolute paths: a Dask worker may run in another folder (or on another machine sharing them)
    configs = [build_config(SyncStageConfig, config_file,
                            dict(values, capture=str(c.absolute()), output=str(o.absolute()),
                                 encoder=None if e is None else str(e.absolute())), names)
               for (c, e), o in zip(jobs, paths, strict=True)]
    reuse_freed_memory()
    res = run_sync_batch(configs, out / BATCH_REPORT, scheduler=scheduler)
    # each capture by its file name, or, where those repeat (run1/capture.pcap, run2/capture.pcap),
    # by its batch name (its output folder)
    files = [Path(r["capture"]).name for r in res.records]
    labels = files if len(set(files)) == len(files) else [r["name"] for r in res.records]
    rows = [("capture", "points", "drops", "status")]
    rows += [(label, "" if r["points"] is None else str(r["points"]),
              "" if r["drops"] is None else str(r["drops"]),
              "ok" if r["status"] == "ok" else f"FAILED: {r['reason']}") for label, r in zip(labels, res.records, strict=True)]
    widths = [max(len(r[i]) for r in rows) for i in range(3)]
    s = res.summary
    click.echo(f"Batch sync: {s['captures']} captures, {s['ok']} ok, {s['failed']} failed ({s['scheduler']}, "
               f"{s['wall_time_s']:.1f} s)")
    for r in rows:
        click.echo(f"  {r[0]:<{widths[0]}}  {r[1]:>{widths[1]}}  {r[2]:>{widths[2]}}  {r[3]}")
    click.echo(f"wrote {out}/<capture>/points.parquet for {s['ok']} captures, {res.report}")
    if res.failed:
        click.get_current_context().exit(1)
