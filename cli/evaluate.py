"""`mirrorlidar evaluate ...`: the paper's evaluation (Table 1, Fig. 4, 12, 16–22) on files.

Each subcommand is parse -> stage config -> stage call -> print; the stages live in
`toolkit.stages` (planes, c2c, dem, trajectory, coverage) and write their outputs and
stage.json (DESIGN.md §4).
"""

from __future__ import annotations

from pathlib import Path

import click

from cli._stage import build_config, deprecated_alias, stage_options
from cli.common import echo_table, parse_floats


@click.group(name="evaluate")
def command() -> None:
    """Evaluate clouds and trajectories: planar features, C2C, DEM, trajectory errors, coverage."""


def tiling_options(f):
    """--tile-m and --scheduler (TilingOptions) of the tiled evaluations."""
    f = click.option("--scheduler", default=None,
                     help="Dask scheduler address (tcp://host:8786) to run the tiles on a cluster "
                          "[default: $DASK_SCHEDULER_ADDRESS, else this machine's cores].")(f)
    return click.option("--tile-m", "tile_m", type=float, default=None,
                        help="Evaluate tile by tile, tiles of this side (m): the same numbers at bounded memory "
                             "[default: only for clouds over 30 M points].")(f)


def _floats(text: str | None, n: int, what: str) -> list[float] | None:
    return None if text is None else parse_floats(text, n, what)


# ------------------------------------------------------------------------------------------ planes
@command.command(name="planes")
@click.option("--reference", type=click.Path(dir_okay=False), help="Reference (TLS) cloud.")
@click.option("--cloud", "clouds", multiple=True, type=click.Path(dir_okay=False),
              help="The system's cloud (same frame); repeat to pool several (e.g. one per station).")
@click.option("--features", type=click.Path(dir_okay=False), default=None,
              help="Planar features YAML (boxes or centre + radius); omit with --auto.")
@click.option("--auto", "auto", is_flag=True, default=None,
              help="Find planar features in the reference (RANSAC + DBSCAN).")
@click.option("--sensor", default=None,
              help="Observing sensor position x,y,z (orients normals, gives distance_m) for features without "
                   "their own.")
@click.option("--stations-from", type=click.Path(dir_okay=False), default=None,
              help="Calibration JSON: without a sensor, each feature is seen from the nearest of its stations.")
@click.option("--stations", default=None, help="With --stations-from: only these stations (comma-separated).")
@click.option("--spacing-m", "spacing_m", type=float, default=None,
              help="Common in-plane grid (m) for the cumulative row [default: sparsest feature's spacing].")
@deprecated_alias("--spacing", "--spacing-m", "spacing_m", type=float)
@click.option("--auto-threshold-m", "auto_threshold_m", type=float, default=None,
              help="RANSAC distance (m) for --auto [default 0.02].")
@deprecated_alias("--auto-threshold", "--auto-threshold-m", "auto_threshold_m", type=float)
@click.option("--auto-min-points", type=int, default=None,
              help="Fewest reference points of a feature found by --auto [default 500].")
@click.option("--auto-max-planes", type=int, default=None, help="Most features found by --auto [default 10].")
@stage_options("Output folder: table.csv/.md/.tex/.html, planes.json, feature figures, stage.json.")
def planes_cmd(reference, clouds, features, auto, sensor, stations_from, stations, spacing_m, auto_threshold_m,
               auto_min_points, auto_max_planes, output, config_file, allow_empty) -> None:
    """Planar features (Table 1): PCA planes on the reference, N(mu, sigma) of both clouds' distances."""
    from toolkit.stages.planes import PlanesConfig, run_planes

    values = {"reference": reference, "clouds": list(clouds) or None, "features": features, "auto": auto,
              "sensor": _floats(sensor, 3, "--sensor"), "stations_from": stations_from,
              "stations": [s for s in stations.split(",") if s] if stations else None, "spacing_m": spacing_m,
              "auto_threshold_m": auto_threshold_m, "auto_min_points": auto_min_points,
              "auto_max_planes": auto_max_planes, "output": output, "allow_empty": allow_empty}
    cfg = build_config(PlanesConfig, config_file, values, {"clouds": "--cloud"})
    res = run_planes(cfg)
    click.echo(res.to_markdown())
    click.echo(f"wrote {Path(cfg.output) / 'table.csv'} (+ .md .tex .html, feature figures)")


# --------------------------------------------------------------------------------------------- c2c
@command.command(name="c2c")
@click.argument("compared", required=False, type=click.Path(dir_okay=False))
@click.argument("reference", required=False, type=click.Path(dir_okay=False))
@click.option("--max-distance-m", "max_distance_m", type=float, default=None,
              help="Search bound (m); farther points get this distance (CloudCompare -MAX_DIST).")
@deprecated_alias("--max-distance", "--max-distance-m", "max_distance_m", type=float)
@click.option("--method", type=click.Choice(["nearest", "local_plane", "m3c2"]), default=None,
              help="nearest = CloudCompare C2C (default); local_plane = signed distance to a k-NN "
                   "least-squares plane; m3c2 = M3C2 via py4dgeo (optional dependency).")
@click.option("--normal-radius-m", "normal_radius_m", type=float, default=None,
              help="M3C2 normal radius (m) [default 0.5].")
@deprecated_alias("--normal-radius", "--normal-radius-m", "normal_radius_m", type=float)
@click.option("--cylinder-radius-m", "cylinder_radius_m", type=float, default=None,
              help="M3C2 cylinder radius (m) [default 0.25].")
@deprecated_alias("--cylinder-radius", "--cylinder-radius-m", "cylinder_radius_m", type=float)
@click.option("-k", "--neighbours", "neighbours", type=int, default=None, help="k for local_plane [default 6].")
@click.option("--viewpoint", default=None,
              help="local_plane: x,y,z the normals face [default 0,0,0]; m3c2: orientation vector [0,0,1].")
@click.option("--export", type=click.Path(dir_okay=False), default=None,
              help="Also write the compared cloud with a distance field (.ply .las .laz .pcd).")
@tiling_options
@stage_options("Output folder: c2c.json, distances.parquet, c2c_histogram.png/.svg, stage.json.")
def c2c_cmd(compared, reference, max_distance_m, method, normal_radius_m, cylinder_radius_m, neighbours,
            viewpoint, export, tile_m, scheduler, output, config_file, allow_empty) -> None:
    """Cloud-to-cloud distances of COMPARED to REFERENCE, CloudCompare style (Fig 12, 18)."""
    from toolkit.stages.c2c import C2CConfig, run_c2c

    values = {"compared": compared, "reference": reference, "max_distance_m": max_distance_m, "method": method,
              "normal_radius_m": normal_radius_m, "cylinder_radius_m": cylinder_radius_m, "neighbours": neighbours,
              "viewpoint": _floats(viewpoint, 3, "--viewpoint"), "export": export, "tile_m": tile_m,
              "scheduler": scheduler, "output": output, "allow_empty": allow_empty}
    cfg = build_config(C2CConfig, config_file, values, {"compared": "COMPARED", "reference": "REFERENCE"})
    res = run_c2c(cfg)
    s = res.statistics
    echo_table([("count", s["count"]), ("mean [m]", s["mean"]), ("std [m]", s["std"]),
                ("median [m]", s["median"]), ("rms [m]", s["rms"]), ("max [m]", s["max"]),
                ("share < 10 cm", s["share_below"]["0.1"]), ("beyond max", s["n_beyond_max"])],
               title=f"C2C ({cfg.method})")
    for w in res.warnings:
        click.echo(f"Warning: {w}", err=True)
    click.echo(f"wrote {Path(cfg.output) / 'c2c.json'}, distances.parquet, c2c_histogram.png/.svg")


# --------------------------------------------------------------------------------------------- dem
@command.command(name="dem")
@click.argument("cloud", required=False, type=click.Path(dir_okay=False))
@click.argument("dem", required=False, type=click.Path(dir_okay=False))
@click.option("--cloud-crs", default=None, help="CRS of the cloud (e.g. EPSG:4326) if its header has none.")
@click.option("--polyline", "polylines", multiple=True,
              help="Cross section 'x1,y1;x2,y2;...' in the DEM's CRS, or a file of x y rows (repeatable).")
@click.option("--auto-sections", is_flag=True, default=None,
              help="Add an east-west and a north-south cross section through the cloud's median.")
@click.option("--corridor-m", "corridor_m", type=float, default=None,
              help="Full corridor width of the cross sections (m) [default 2].")
@deprecated_alias("--corridor", "--corridor-m", "corridor_m", type=float)
@click.option("--fill-gaps", type=click.Path(dir_okay=False), default=None,
              help="Write the DEM with nodata cells filled from the cloud to this GeoTIFF/ASC.")
@tiling_options
@stage_options("Output folder: dem.json, differences.parquet, dem_difference.png/.svg, cross sections, stage.json.")
def dem_cmd(cloud, dem, cloud_crs, polylines, auto_sections, corridor_m, fill_gaps, tile_m, scheduler, output,
            config_file, allow_empty) -> None:
    """Vertical differences CLOUD - DEM, cross sections, gap filling (Fig 19-22)."""
    from toolkit.stages.dem import DEMConfig, run_dem

    values = {"cloud": cloud, "dem": dem, "cloud_crs": cloud_crs, "polylines": list(polylines) or None,
              "auto_sections": auto_sections, "corridor_m": corridor_m, "fill_gaps": fill_gaps, "tile_m": tile_m,
              "scheduler": scheduler, "output": output, "allow_empty": allow_empty}
    cfg = build_config(DEMConfig, config_file, values, {"cloud": "CLOUD", "dem": "DEM", "polylines": "--polyline"})
    res = run_dem(cfg)
    s = res.statistics
    echo_table([("count", s["count"]), ("excluded", s["excluded"]), ("mean [m]", s["mean"]),
                ("std [m]", s["std"]), ("median [m]", s["median"]), ("rms [m]", s["rms"])], title="cloud − DEM")
    if res.gap_fill_summary is not None:
        click.echo(f"filled {res.gap_fill_summary['filled_cells']} nodata cells -> {cfg.fill_gaps}")
    click.echo(f"wrote {Path(cfg.output) / 'dem.json'}, differences.parquet, dem_difference.png/.svg")


# -------------------------------------------------------------------------------------- trajectory
#: evo's pose-relation names -> ours (both accepted).
POSE_RELATIONS = {"trans": "trans", "trans_part": "trans", "rot_deg": "rot_deg", "angle_deg": "rot_deg",
                  "full": "full"}
DELTA_UNITS = {"m": "m", "frames": "frames", "f": "frames"}


@command.command(name="trajectory")
@click.argument("reference", required=False, type=click.Path(dir_okay=False))
@click.argument("estimate", required=False, type=click.Path(dir_okay=False))
@click.option("-a", "--align", "align", type=click.Choice(["se3", "sim3", "scale", "origin", "none"]),
              is_flag=False, flag_value="se3", default=None,
              help="Align the estimate (evo/Umeyama): -a alone is SE(3) (with -s: Sim(3)); or name it: "
                   "se3, sim3, scale, origin, none [default se3].")
@click.option("-s", "--correct-scale", is_flag=True, default=False,
              help="Correct the scale (evo): with -a Sim(3), alone scale only.")
@click.option("--align-origin", is_flag=True, default=False, help="Align the first poses only (evo).")
@click.option("--max-diff-s", "max_diff_s", type=float, default=None,
              help="Time association tolerance (s) [default 0.01].")
@deprecated_alias("--max-diff", "--max-diff-s", "max_diff_s", type=float)
@click.option("--t-offset-s", "t_offset_s", type=float, default=None,
              help="Added to the estimate's times (s) [default 0].")
@deprecated_alias("--t-offset", "--t-offset-s", "t_offset_s", type=float)
@click.option("-r", "--pose-relation", "pose_relation", type=click.Choice(list(POSE_RELATIONS)), default=None,
              help="Pose relation of APE and RPE: trans (trans_part, m), rot_deg (angle_deg) or full [default trans].")
@deprecated_alias("--relation", "-r/--pose-relation", "pose_relation", type=click.Choice(list(POSE_RELATIONS)))
@click.option("-d", "--delta", "delta", type=float, default=None,
              help="RPE: distance between the pose pairs, in --delta-unit [default 1].")
@deprecated_alias("--rpe-delta", "-d/--delta", "delta", type=float)
@click.option("-u", "--delta-unit", "delta_unit", type=click.Choice(list(DELTA_UNITS)), default=None,
              help="Unit of --delta: m (metres travelled) or f/frames [default m].")
@deprecated_alias("--rpe-unit", "-u/--delta-unit", "delta_unit", type=click.Choice(list(DELTA_UNITS)))
@click.option("--all-pairs", is_flag=True, default=None, help="RPE over all pairs, not only consecutive ones.")
@stage_options("Output folder: trajectory.json, trajectory_errors.csv, ape.csv, rpe.csv, figures, stage.json.")
def trajectory_cmd(reference, estimate, align, correct_scale, align_origin, max_diff_s, t_offset_s, pose_relation,
                   delta, delta_unit, all_pairs, output, config_file, allow_empty) -> None:
    """APE and RPE (through evo) of ESTIMATE against REFERENCE, both TUM files."""
    from toolkit.stages.trajectory import TrajectoryConfig, run_trajectory

    if align_origin:
        if align not in (None, "origin"):
            raise click.UsageError("--align-origin excludes --align " + align)
        align = "origin"
    if correct_scale:
        align = {None: "scale", "se3": "sim3", "sim3": "sim3", "scale": "scale"}.get(align)
        if align is None:
            raise click.UsageError("-s/--correct-scale goes with -a (Sim(3)) or alone (scale only)")
    values = {"reference": reference, "estimate": estimate, "align": align, "max_diff_s": max_diff_s,
              "t_offset_s": t_offset_s, "pose_relation": POSE_RELATIONS.get(pose_relation),
              "delta": delta, "delta_unit": DELTA_UNITS.get(delta_unit), "all_pairs": all_pairs,
              "output": output, "allow_empty": allow_empty}
    cfg = build_config(TrajectoryConfig, config_file, values, {"reference": "REFERENCE", "estimate": "ESTIMATE",
                                                               "align": "--align"})
    res = run_trajectory(cfg)
    core = res.core
    rows = [("matched poses", core.n_matched), ("alignment", core.alignment), ("scale", core.scale)]
    for m in (core.ape, core.rpe):
        rows += [(f"{m.name.split()[0]} rmse [{m.unit}]", m.statistics["rmse"]),
                 (f"{m.name.split()[0]} median [{m.unit}]", m.statistics["median"]),
                 (f"{m.name.split()[0]} max [{m.unit}]", m.statistics["max"])]
    echo_table(rows, title="trajectory errors (evo)")
    for w in res.warnings:
        click.echo(f"Warning: {w}", err=True)
    click.echo(f"wrote {Path(cfg.output) / 'trajectory.json'}, trajectory_errors.csv, figures")


# ---------------------------------------------------------------------------------------- coverage
@command.command(name="coverage")
@click.option("--input", "inputs", multiple=True,
              help="NAME=FILE[:FOV]: ray directions or points (x y z, column t) in the sensor frame; "
                   "FOV livox|rig|vlp16|cone:..|band:.. [default: NAME if a preset]. Repeatable.")
@click.option("--ranges", "ranges", multiple=True,
              help="NAME=FILE[@x,y,z]: range statistics of the points' distances from x,y,z [default origin]. "
                   "Repeatable.")
@click.option("--simulate-seconds", "simulate_seconds", type=float, default=None,
              help="Simulate the bare Livox, the mirror rig and the VLP-16 for this many seconds.")
@deprecated_alias("--simulate", "--simulate-seconds", "simulate_seconds", type=float)
@click.option("--rpm", type=float, default=None, help="Mirror speed (RPM) of the simulated rig [default 100].")
@click.option("--resolution-deg", "resolution_deg", type=float, default=None,
              help="Cell size (degrees) [default 0.2].")
@deprecated_alias("--resolution", "--resolution-deg", "resolution_deg", type=float)
@stage_options("Output folder: coverage.json, coverage.csv, figures, stage.json.")
def coverage_cmd(inputs, ranges, simulate_seconds, rpm, resolution_deg, output, config_file, allow_empty) -> None:
    """Angular coverage of the field of view against integration time, and ranges."""
    from toolkit.stages.coverage import CoverageConfig, run_coverage

    values = {"inputs": list(inputs) or None, "ranges": list(ranges) or None, "simulate_seconds": simulate_seconds,
              "rpm": rpm, "resolution_deg": resolution_deg, "output": output, "allow_empty": allow_empty}
    cfg = build_config(CoverageConfig, config_file, values, {"inputs": "--input"})
    res = run_coverage(cfg)
    rows = []
    for k, v in res.statistics["sensors"].items():
        rows.append((f"{k}: covered after {v['duration_s']:.3g} s", f"{100 * v['final_coverage']:.1f} %"))
        rows.append((f"{k}: time to 90 %", v["time_to_90pct_s"]))
    for k, v in res.statistics["ranges"].items():
        rows.append((f"{k}: max range [m]", v.get("max_m", float("nan"))))
    echo_table(rows, title=f"angular coverage ({cfg.resolution_deg:g}° cells)")
    click.echo(f"wrote {Path(cfg.output) / 'coverage.json'}, coverage.csv, figures")
