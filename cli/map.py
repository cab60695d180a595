"""`mirrorlidar map CONFIG.yaml -o OUTDIR`: motion unwarping, submaps, NDT and the factor graph (§5).

Writes OUTDIR/trajectory_tum.txt (the optimised base_link trajectory), OUTDIR/map.ply (points
with scalar fields submap_id, t and intensity; also map.las with `output.las`; streamed submap by submap),
OUTDIR/graph.json and OUTDIR/stage.json. The driver is the map stage, `toolkit.stages.map.run_map`.
Progress: bars on a terminal, else one line per phase on stderr (``map: unwarp: 134 chunks in 9.8 s``).
"""

from __future__ import annotations

import contextlib
import logging
import sys
from collections.abc import Callable, Iterator

import click

from cli._stage import build_config, stage_options
from toolkit.stages import map as map_stage
from toolkit.stages.map import MapStageConfig, ScanMapStageConfig

#: The options of a scan-sequence run, by config field.
SCAN_FLAGS = {"initial_poses": "--initial-poses", "scan_period_s": "--scan-period-s",
              "odometry_voxel_m": "--odometry-voxel-m", "min_range_m": "--min-range-m", "max_range_m": "--max-range-m",
              "map_voxel_m": "--map-voxel-m", "odometry_min_fitness": "--odometry-min-fitness",
              "grid_radius_m": "--grid-radius-m", "search_every_scan": "--search-every-scan"}


class _EchoHandler(logging.Handler):
    """Log records as plain lines on click's stderr (the one a CliRunner captures, too)."""

    def __init__(self, prefix: str) -> None:
        super().__init__(logging.INFO)
        self.prefix = prefix

    def emit(self, record: logging.LogRecord) -> None:
        click.echo(f"{self.prefix}{record.getMessage()}", err=True)


@contextlib.contextmanager
def phase_reporting(prefix: str = "map: ") -> Iterator[Callable | None]:
    """The progress callable for a mapping run: tqdm bars when stderr is a terminal; otherwise
    None, and one line per finished phase (`toolkit.mapping.pipeline.PROGRESS_LOG`) on stderr."""
    from cli.common import progress
    from toolkit.mapping.pipeline import PROGRESS_LOG

    if sys.stderr.isatty():
        yield progress
        return
    handler, level, propagate = _EchoHandler(prefix), PROGRESS_LOG.level, PROGRESS_LOG.propagate
    PROGRESS_LOG.addHandler(handler)
    PROGRESS_LOG.setLevel(logging.INFO)
    PROGRESS_LOG.propagate = False  # not twice with -v
    try:
        yield None
    finally:
        PROGRESS_LOG.removeHandler(handler)
        PROGRESS_LOG.setLevel(level)
        PROGRESS_LOG.propagate = propagate


@click.command(name="map")
@click.argument("map_config", metavar="CONFIG.yaml", required=False, type=click.Path(dir_okay=False))
@click.option("--scans", type=click.Path(file_okay=False), default=None,
              help="Map a folder of scans (PCD, PLY, LAS/LAZ, E57, KITTI .bin; natural name order) instead of CONFIG.yaml.")
@click.option("--bag", type=click.Path(), default=None,
              help="Map the scans of a ROS1/ROS2 bag (PointCloud2, or Livox CustomMsg joined per --scan-period).")
@click.option("--topic", default=None, help="With --bag: the point topic (default: the only one).")
@click.option("--initial-poses", type=click.Path(dir_okay=False), default=None,
              help="With --scans: a rough pose per scan (TUM by time, KITTI, or the IMM 4x4 XML), used as the "
                   "odometry prediction and as odometry factors.")
@click.option("--scan-period-s", "--scan-period", "scan_period_s", type=float, default=None,
              help="With --scans: seconds between scans when the folder has no times.txt (default 0.1).")
@click.option("--odometry-voxel-m", "odometry_voxel_m", type=float, default=None,
              help="With --scans: voxel size of the checked odometry, m (default 0.5).")
@click.option("--min-range-m", "min_range_m", type=float, default=None,
              help="With --scans: drop points closer than this to the scanner, m (default 1).")
@click.option("--max-range-m", "max_range_m", type=float, default=None,
              help="With --scans: drop points farther than this from the scanner, m (default 80).")
@click.option("--map-voxel-m", "map_voxel_m", type=float, default=None,
              help="With --scans: one map point per voxel per scan, m (default 0.05).")
@click.option("--odometry-min-fitness", "odometry_min_fitness", type=float, default=None,
              help="With --scans: inlier share a frame's registration needs (default 0.6; 0.3 suits "
                   "stop-and-go scans metres apart).")
@click.option("--grid-radius-m", "grid_radius_m", type=float, default=None,
              help="With --scans: search a lost frame over headings x translations within this radius of "
                   "its prediction, m (default 0: off; set it to the largest step between scans).")
@click.option("--search-every-scan", "search_every_scan", is_flag=True, default=None,
              help="With --scans, --grid-radius-m and no --initial-poses: search every scan, the tracked pose "
                   "competing, not only a lost one (stop-and-go scans along a street, where tracking can slide "
                   "and still fit); one search per scan.")
@stage_options("Output folder: trajectory_tum.txt, map.ply, graph.json, stage.json (with --scans also map.laz, "
               "health.json).")
def command(map_config, scans, bag, topic, initial_poses, scan_period_s, odometry_voxel_m, min_range_m, max_range_m,
            map_voxel_m, odometry_min_fitness, grid_radius_m, search_every_scan, output, config_file,
            allow_empty) -> None:
    """Unwarp, aggregate submaps, match them with NDT and optimise the factor graph (paper §5).

    \b
    The config (YAML, paths relative to it) names the lidar stream (mirror point table +
    calibration, or a VLP-16 pcap), the trajectory source (csv / bag / ekf / kiss_icp), the AHRS
    attitude priors and the mapping options; `mirrorlidar simulate mapping` writes a ready one.
    \b
    Or `--scans DIR [--initial-poses FILE]`: a folder of scans, times from DIR/times.txt (one per
    scan) else index x --scan-period; checked odometry (recovers lost registrations, per-frame
    health in health.json), GICP between scans, loop closures, factor graph; one pose per scan.
    """
    from cli.common import echo_table

    scan_flags = {"initial_poses": initial_poses, "scan_period_s": scan_period_s, "odometry_voxel_m": odometry_voxel_m,
                  "min_range_m": min_range_m, "max_range_m": max_range_m, "map_voxel_m": map_voxel_m,
                  "odometry_min_fitness": odometry_min_fitness, "grid_radius_m": grid_radius_m,
                  "search_every_scan": search_every_scan}
    if scans is not None or bag is not None:
        if map_config is not None:
            raise click.UsageError("Give either CONFIG.yaml or --scans DIR / --bag FILE, not both.")
        names = {"scans": "--scans", "bag": "--bag", "topic": "--topic", **SCAN_FLAGS}
        cfg = build_config(ScanMapStageConfig, config_file, {"scans": scans, "bag": bag, "topic": topic, "output": output,
                                                            "allow_empty": allow_empty, **scan_flags}, names)
        with phase_reporting() as progress:
            res = map_stage.run_scan_map(cfg, progress=progress)
        stats = dict(res.statistics)
        summary = stats.pop("odometry", "")
        echo_table([(k, v) for k, v in stats.items()], title=f"map -> {cfg.output}")
        click.echo(summary, err=bool(res.statistics.get("failed")))
        for w in res.warnings:
            if w != summary:
                click.echo(f"Warning: {w}", err=True)
        return
    given = [SCAN_FLAGS[k] for k, v in scan_flags.items() if v is not None] + (["--topic"] if topic is not None else [])
    if given:
        raise click.UsageError(f"{given[0]} needs --scans DIR or --bag FILE.")
    if map_config is None and config_file is None:
        raise click.UsageError("Missing argument 'CONFIG.yaml' (or --scans DIR).")
    cfg = build_config(MapStageConfig, config_file, {"map_config": map_config, "output": output,
                                                    "allow_empty": allow_empty}, {"map_config": "CONFIG.yaml"})
    with phase_reporting() as progress:
        res = map_stage.run_map(cfg, progress=progress)
    echo_table([(k, v) for k, v in res.statistics.items()], title=f"map -> {cfg.output}")
