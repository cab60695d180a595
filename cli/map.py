"""`mirrorlidar map CONFIG.yaml -o OUTDIR`: motion unwarping, submaps, NDT and the factor graph (§5).

Writes OUTDIR/trajectory_tum.txt (the optimised base_link trajectory), OUTDIR/map.ply (points
with scalar fields submap_id and t; also map.las with `output.las`), OUTDIR/graph.json and
OUTDIR/stage.json. The driver is the map stage, `toolkit.stages.map.run_map`.
"""

from __future__ import annotations

import click

from cli._stage import build_config, stage_options
from toolkit.stages import map as map_stage
from toolkit.stages.map import MapStageConfig, _ekf_from_bag, _trajectory_from_bag, load_config  # noqa: F401 - kept importable for older callers

#: The former driver `run_map(cfg, out_dir)` (a validated MapConfig and a folder), kept for
#: benchmarks/bench_mapping.py and older scripts; the stage function is `toolkit.stages.map.run_map`.
run_map = map_stage.map_from_config


@click.command(name="map")
@click.argument("map_config", metavar="CONFIG.yaml", required=False, type=click.Path(dir_okay=False))
@stage_options("Output folder: trajectory_tum.txt, map.ply, graph.json, stage.json.")
def command(map_config, output, config_file, allow_empty) -> None:
    """Unwarp, aggregate submaps, match them with NDT and optimise the factor graph (paper §5).

    \b
    The config (YAML, paths relative to it) names the lidar stream (mirror point table +
    calibration, or a VLP-16 pcap), the trajectory source (csv / bag / ekf / kiss_icp), the AHRS
    attitude priors and the mapping options; `mirrorlidar simulate mapping` writes a ready one.
    """
    from cli.common import echo_table, progress

    if map_config is None and config_file is None:
        raise click.UsageError("Missing argument 'CONFIG.yaml'.")
    cfg = build_config(MapStageConfig, config_file, {"map_config": map_config, "output": output,
                                                    "allow_empty": allow_empty}, {"map_config": "CONFIG.yaml"})
    res = map_stage.run_map(cfg, progress=progress)
    echo_table([(k, v) for k, v in res.statistics.items()], title=f"map -> {cfg.output}")
