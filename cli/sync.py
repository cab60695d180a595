"""`mirrorlidar sync CAPTURE -o POINTS.parquet`: ingest, PPS timestamp repair, encoder angles (§4)."""

from __future__ import annotations

import click

from cli.common import echo_table, progress, reuse_freed_memory
from toolkit.errors import InputError
from toolkit.io.tables import CODECS


@click.command("sync")
@click.argument("capture", type=click.Path(dir_okay=True, path_type=str))
@click.option("-o", "--output", "output", required=True, type=click.Path(dir_okay=False, path_type=str),
              help="Output point table (.parquet): t x y z intensity angle flags.")
@click.option("--encoder", "encoder_log", type=click.Path(exists=True, dir_okay=False, path_type=str),
              help="Encoder log (pcap or raw .enc) for LVX or bag captures.")
@click.option("--method", type=click.Choice(["robust", "helper"]), default="robust", show_default=True,
              help="Whole-second reconstruction: host-time estimator, or the paper's helper register.")
@click.option("--livox-port", type=int, default=56001, show_default=True, help="UDP port of the Livox stream.")
@click.option("--encoder-port", type=int, default=10001, show_default=True, help="UDP port of the encoder stream.")
@click.option("--by", type=click.Choice(["dst", "src"]), default="dst", show_default=True,
              help="Demultiplex streams by destination or source port.")
@click.option("--counts-per-rev", type=int, default=15200, show_default=True)
@click.option("--encoder-rate-hz", type=float, default=1000.0, show_default=True)
@click.option("--max-gap-ms", type=float, default=5.0, show_default=True,
              help="Points without bracketing encoder samples this close get NaN angle + a flag.")
@click.option("--smooth-window", type=int, default=9, show_default=True,
              help="Encoder samples in the local quadratic fit (0 = none).")
@click.option("--prelock", type=click.Choice(["exclude", "fit"]), default="exclude", show_default=True,
              help="Packets before PPS lock (timestamp type 0): drop, or map onto controller time by a fit.")
@click.option("--keep-empty", is_flag=True, help="Keep zero (no-return) points, flagged.")
@click.option("--livox-drift-ppm", type=float, default=0.0, show_default=True,
              help="Livox clock drift assumed until one is measured at a PPS wrap (or for bags).")
@click.option("--compression", type=click.Choice(list(CODECS)), default="fast", show_default=True,
              help="Parquet codec: fast stores coordinates plain and compresses time/intensity/flags "
                   "(quickest to write); lz4 is ~30 % smaller, zstd smaller still and slowest.")
@click.option("--lvx-start", type=float, default=None, help="Host time (s) of the first LVX frame.")
@click.option("--topic", default=None, help="CustomMsg topic of a bag capture.")
def command(capture, output, encoder_log, method, livox_port, encoder_port, by, counts_per_rev, encoder_rate_hz,
            max_gap_ms, smooth_window, prelock, keep_empty, livox_drift_ppm, compression, lvx_start, topic):
    """Turn a raw CAPTURE (pcap/pcapng, LVX + --encoder, or bag + --encoder) into a point table.

    Writes OUTPUT (.parquet, columns t x y z intensity angle flags; t in controller seconds,
    angle in [0, 2π) at each point's own time), OUTPUT's .health.json and .timing.parquet
    (the Fig. 7 series), and prints the capture-health table.
    """
    from toolkit.sync import SyncConfig, sync_capture
    from toolkit.sync.health import health_rows

    if not output.endswith(".parquet"):
        raise InputError(f"{output}: the sync output must be a .parquet point table")
    cfg = SyncConfig(method=method, counts_per_rev=counts_per_rev, encoder_rate_hz=encoder_rate_hz,
                     max_gap_s=max_gap_ms * 1e-3, smooth_window=smooth_window, prelock=prelock,
                     keep_empty=keep_empty, livox_drift_ppm=livox_drift_ppm)
    opts = {"livox_port": livox_port, "encoder_port": encoder_port, "by": by}
    if lvx_start is not None:
        opts["lvx_start"] = lvx_start
    if topic is not None:
        opts["topic"] = topic
    reuse_freed_memory()  # fewer page faults on the per-chunk arrays (see its docstring)
    res = sync_capture(capture, output, cfg, encoder_log=encoder_log,
                       progress=lambda it: progress(it, desc="sync", unit="chunk"), compression=compression, **opts)
    echo_table(health_rows(res.health), title=f"Capture health: {capture}")
    click.echo(f"wrote {res.points} ({res.health['livox']['points_written']} points), {res.health_path.name}, "
               f"{res.timing_path.name}")
