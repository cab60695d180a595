"""`mirrorlidar evaluate ...`: the paper's evaluation (Table 1, Fig. 4, 12, 16–22) on files.

Thin over :mod:`toolkit.evaluation`: read the inputs, call the evaluation, let its result save
itself (outputs per DESIGN.md §4), print a short summary.
"""

from __future__ import annotations

from pathlib import Path

import click
import numpy as np

from cli.common import echo_table, parse_floats
from toolkit.errors import InputError


@click.group(name="evaluate")
def command() -> None:
    """Evaluate clouds and trajectories: planar features, C2C, DEM, trajectory errors, coverage."""


def _read(path: str, what: str):
    from toolkit.io.clouds import read_cloud

    cloud = read_cloud(path)
    if len(cloud) == 0:
        raise InputError(f"{path}: {what} cloud has no points")
    return cloud


def _vec3(text: str | None, what: str) -> np.ndarray | None:
    return None if text is None else np.array(parse_floats(text, 3, what))


# ------------------------------------------------------------------------------------------ planes
@command.command(name="planes")
@click.option("--reference", required=True, type=click.Path(dir_okay=False), help="Reference (TLS) cloud.")
@click.option("--cloud", required=True, type=click.Path(dir_okay=False), help="The system's cloud (same frame).")
@click.option("--features", type=click.Path(dir_okay=False), default=None,
              help="Planar features YAML (boxes or centre + radius); omit with --auto.")
@click.option("--auto", "auto", is_flag=True, help="Find planar features in the reference (RANSAC + DBSCAN).")
@click.option("--sensor", default=None, help="Observing sensor position x,y,z (orients normals, distances).")
@click.option("--spacing", type=float, default=None,
              help="Common in-plane grid (m) for the cumulative row [default: sparsest feature's spacing].")
@click.option("--auto-threshold", type=float, default=0.02, show_default=True, help="RANSAC distance (m).")
@click.option("--auto-min-points", type=int, default=500, show_default=True)
@click.option("--auto-max-planes", type=int, default=10, show_default=True)
@click.option("-o", "--out", "out", required=True, type=click.Path(file_okay=False), help="Output folder.")
def planes_cmd(reference: str, cloud: str, features: str | None, auto: bool, sensor: str | None,
               spacing: float | None, auto_threshold: float, auto_min_points: int, auto_max_planes: int,
               out: str) -> None:
    """Planar features (Table 1): PCA planes on the reference, N(mu, sigma) of both clouds' distances."""
    import yaml

    from toolkit.evaluation.planes import detect_planar_features, evaluate_planes, features_from_config

    if (features is None) == (not auto):
        raise InputError("give either --features FEATURES.yaml or --auto")
    if spacing is not None and spacing <= 0:
        raise InputError(f"--spacing: must be positive, got {spacing}")
    ref = _read(reference, "reference").xyz
    sys_ = _read(cloud, "system").xyz
    s = _vec3(sensor, "--sensor")
    if features is not None:
        p = Path(features)
        if not p.is_file():
            raise InputError(f"{features}: file not found")
        try:
            cfg = yaml.safe_load(p.read_text(encoding="utf-8"))
        except yaml.YAMLError as exc:
            raise InputError(f"{features}: not valid YAML ({str(exc).splitlines()[0]})") from None
        feats, yaml_sensor = features_from_config(cfg, features)
        if s is None:
            s = yaml_sensor
    else:
        feats = detect_planar_features(ref, distance_threshold=auto_threshold, min_points=auto_min_points,
                                       max_planes=auto_max_planes)
        if not feats:
            raise InputError(f"{reference}: no planar feature with {auto_min_points} points found")
    res = evaluate_planes(ref, sys_, feats, sensor=s, spacing_m=spacing)
    res.save(out)
    click.echo(res.to_markdown())
    click.echo(f"wrote {Path(out) / 'table.csv'} (+ .md .tex .html, feature figures)")


# --------------------------------------------------------------------------------------------- c2c
@command.command(name="c2c")
@click.argument("compared", type=click.Path(dir_okay=False))
@click.argument("reference", type=click.Path(dir_okay=False))
@click.option("--max-distance", type=float, default=None,
              help="Search bound (m); farther points get this distance (CloudCompare -MAX_DIST).")
@click.option("--method", type=click.Choice(["nearest", "local_plane", "m3c2"]), default="nearest",
              show_default=True, help="nearest = CloudCompare C2C; local_plane = signed distance to a k-NN "
              "least-squares plane; m3c2 = M3C2 via py4dgeo (optional dependency).")
@click.option("--normal-radius", type=float, default=0.5, show_default=True, help="M3C2 normal radius (m).")
@click.option("--cylinder-radius", type=float, default=0.25, show_default=True, help="M3C2 cylinder radius (m).")
@click.option("-k", "--neighbours", "k", type=int, default=6, show_default=True, help="k for local_plane.")
@click.option("--viewpoint", default=None,
              help="local_plane: x,y,z the normals face [default 0,0,0]; m3c2: orientation vector [0,0,1].")
@click.option("--export", type=click.Path(dir_okay=False), default=None,
              help="Also write the compared cloud with a distance field (.ply .las .laz .pcd).")
@click.option("-o", "--out", "out", required=True, type=click.Path(file_okay=False), help="Output folder.")
def c2c_cmd(compared: str, reference: str, max_distance: float | None, method: str, normal_radius: float,
            cylinder_radius: float, k: int, viewpoint: str | None, export: str | None, out: str) -> None:
    """Cloud-to-cloud distances of COMPARED to REFERENCE, CloudCompare style (Fig 12, 18)."""
    from toolkit.evaluation.c2c import c2c_distances

    if max_distance is not None and max_distance <= 0:
        raise InputError(f"--max-distance: must be positive, got {max_distance}")
    if k < 3:
        raise InputError(f"--neighbours: needs at least 3, got {k}")
    if export is not None and Path(export).suffix.lower() not in (".ply", ".las", ".laz", ".pcd"):
        raise InputError(f"--export {export}: use .ply, .las, .laz or .pcd")
    c = _read(compared, "compared").xyz
    r = _read(reference, "reference").xyz
    if method == "m3c2":
        from toolkit.evaluation.c2c import m3c2_distances

        if normal_radius <= 0 or cylinder_radius <= 0:
            raise InputError("--normal-radius and --cylinder-radius must be positive")
        try:
            res = m3c2_distances(c, r, normal_radius=normal_radius, cylinder_radius=cylinder_radius,
                                 max_distance=max_distance or 1.0, orientation=_vec3(viewpoint, "--viewpoint"),
                                 keep_points=export is not None)
        except ImportError as exc:
            raise InputError(str(exc)) from None
    else:
        res = c2c_distances(c, r, max_distance=max_distance, method=method, k=k,
                            viewpoint=_vec3(viewpoint, "--viewpoint"), keep_points=export is not None)
    res.save(out, export=export)
    s = res.summary()
    echo_table([("count", s["count"]), ("mean [m]", s["mean"]), ("std [m]", s["std"]),
                ("median [m]", s["median"]), ("rms [m]", s["rms"]), ("max [m]", s["max"]),
                ("share < 10 cm", s["share_below"]["0.1"]), ("beyond max", s["n_beyond_max"])],
               title=f"C2C ({method})")
    click.echo(f"wrote {Path(out) / 'c2c.json'}, distances.parquet, c2c_histogram.png/.svg")


# --------------------------------------------------------------------------------------------- dem
def _polyline(text: str) -> np.ndarray:
    p = Path(text)
    if p.is_file():
        try:
            a = np.loadtxt(p, delimiter=None if "," not in p.read_text()[:200] else ",", ndmin=2)
        except ValueError as exc:
            raise InputError(f"{text}: polyline file must hold x y rows ({exc})") from None
        return a[:, :2]
    try:
        a = np.array([[float(v) for v in pair.split(",")] for pair in text.replace(" ", ";").split(";") if pair])
    except ValueError:
        raise InputError(f"--polyline {text!r}: expected 'x1,y1;x2,y2;...' or a file of x y rows") from None
    if a.ndim != 2 or a.shape[1] != 2 or a.shape[0] < 2:
        raise InputError(f"--polyline {text!r}: needs at least two x,y vertices")
    return a


@command.command(name="dem")
@click.argument("cloud", type=click.Path(dir_okay=False))
@click.argument("dem", type=click.Path(dir_okay=False))
@click.option("--cloud-crs", default=None, help="CRS of the cloud (e.g. EPSG:4326) if its header has none.")
@click.option("--polyline", "polylines", multiple=True,
              help="Cross section 'x1,y1;x2,y2;...' in the DEM's CRS, or a file of x y rows (repeatable).")
@click.option("--corridor", type=float, default=2.0, show_default=True, help="Full corridor width (m).")
@click.option("--fill-gaps", type=click.Path(dir_okay=False), default=None,
              help="Write the DEM with nodata cells filled from the cloud to this GeoTIFF/ASC.")
@click.option("-o", "--out", "out", required=True, type=click.Path(file_okay=False), help="Output folder.")
def dem_cmd(cloud: str, dem: str, cloud_crs: str | None, polylines: tuple[str, ...], corridor: float,
            fill_gaps: str | None, out: str) -> None:
    """Vertical differences CLOUD - DEM, cross sections, gap filling (Fig 19-22)."""
    from toolkit.evaluation.dem import dem_differences
    from toolkit.evaluation.dem import fill_gaps as do_fill
    from toolkit.io.dem import read_dem

    if corridor <= 0:
        raise InputError(f"--corridor: must be positive, got {corridor}")
    c = _read(cloud, "cloud")
    grid = read_dem(dem)
    crs = cloud_crs if cloud_crs is not None else c.crs
    lines = [_polyline(p) for p in polylines]
    res = dem_differences(c.xyz, grid, cloud_crs=crs, polylines=lines, corridor_width=corridor)
    res.save(out)
    s = res.summary()
    echo_table([("count", s["count"]), ("excluded", s["excluded"]), ("mean [m]", s["mean"]),
                ("std [m]", s["std"]), ("median [m]", s["median"]), ("rms [m]", s["rms"])], title="cloud − DEM")
    if fill_gaps is not None:
        g = do_fill(grid, c.xyz, cloud_crs=crs)
        outdir = Path(fill_gaps).parent
        g.save(outdir, name=Path(fill_gaps).name)
        click.echo(f"filled {g.summary()['filled_cells']} nodata cells -> {fill_gaps}")
    click.echo(f"wrote {Path(out) / 'dem.json'}, differences.parquet, dem_difference.png/.svg")


# -------------------------------------------------------------------------------------- trajectory
@command.command(name="trajectory")
@click.argument("reference", type=click.Path(dir_okay=False))
@click.argument("estimate", type=click.Path(dir_okay=False))
@click.option("--align", type=click.Choice(["se3", "sim3", "scale", "origin", "none"]), default="se3",
              show_default=True, help="Alignment of the estimate before the errors (evo/Umeyama).")
@click.option("--max-diff", type=float, default=0.01, show_default=True, help="Time association tolerance (s).")
@click.option("--t-offset", type=float, default=0.0, show_default=True, help="Added to the estimate's times.")
@click.option("--relation", type=click.Choice(["trans", "rot_deg", "full"]), default="trans", show_default=True)
@click.option("--rpe-delta", type=float, default=1.0, show_default=True)
@click.option("--rpe-unit", type=click.Choice(["m", "frames"]), default="m", show_default=True)
@click.option("--all-pairs", is_flag=True, help="RPE over all pairs, not only consecutive ones.")
@click.option("-o", "--out", "out", required=True, type=click.Path(file_okay=False), help="Output folder.")
def trajectory_cmd(reference: str, estimate: str, align: str, max_diff: float, t_offset: float, relation: str,
                   rpe_delta: float, rpe_unit: str, all_pairs: bool, out: str) -> None:
    """APE and RPE (through evo) of ESTIMATE against REFERENCE, both TUM files."""
    from toolkit.evaluation.trajectory import evaluate_trajectory
    from toolkit.io.trajectory import read_tum

    if max_diff <= 0 or rpe_delta <= 0:
        raise InputError("--max-diff and --rpe-delta must be positive")
    res = evaluate_trajectory(read_tum(reference), read_tum(estimate), align=align, max_diff=max_diff,
                              t_offset=t_offset, relation=relation, rpe_delta=rpe_delta, rpe_unit=rpe_unit,
                              rpe_all_pairs=all_pairs)
    res.save(out)
    rows = [("matched poses", res.n_matched), ("alignment", align), ("scale", res.scale)]
    for m in (res.ape, res.rpe):
        rows += [(f"{m.name.split()[0]} rmse [{m.unit}]", m.statistics["rmse"]),
                 (f"{m.name.split()[0]} median [{m.unit}]", m.statistics["median"]),
                 (f"{m.name.split()[0]} max [{m.unit}]", m.statistics["max"])]
    echo_table(rows, title="trajectory errors (evo)")
    click.echo(f"wrote {Path(out) / 'trajectory.json'}, trajectory_errors.csv, figures")


# ---------------------------------------------------------------------------------------- coverage
def _fov(text: str):
    from toolkit.evaluation.coverage import LIVOX_MID40, MIRROR_RIG, VLP16, FieldOfView

    presets = {"livox": LIVOX_MID40, "rig": MIRROR_RIG, "vlp16": VLP16}
    if text in presets:
        return presets[text]
    kind, _, vals = text.partition(":")
    try:
        v = [float(x) for x in vals.split(",")]
        if kind == "cone" and len(v) == 4:
            return FieldOfView.cone(v[:3], v[3])
        if kind == "band" and len(v) == 5:
            return FieldOfView.band(v[:3], v[3], v[4])
    except ValueError:
        pass
    raise InputError(f"FOV {text!r}: use livox, rig, vlp16, cone:ax,ay,az,half_deg or band:ax,ay,az,elmin,elmax")


@command.command(name="coverage")
@click.option("--input", "inputs", multiple=True,
              help="NAME=FILE[:FOV]: ray directions or points (x y z, column t) in the sensor frame; "
                   "FOV livox|rig|vlp16|cone:..|band:.. [default: NAME if a preset]. Repeatable.")
@click.option("--simulate", "sim_seconds", type=float, default=None,
              help="Simulate the bare Livox, the mirror rig and the VLP-16 for this many seconds.")
@click.option("--rpm", type=float, default=100.0, show_default=True, help="Mirror speed for --simulate.")
@click.option("--resolution", type=float, default=0.2, show_default=True, help="Cell size (degrees).")
@click.option("-o", "--out", "out", required=True, type=click.Path(file_okay=False), help="Output folder.")
def coverage_cmd(inputs: tuple[str, ...], sim_seconds: float | None, rpm: float, resolution: float, out: str) -> None:
    """Angular coverage of the field of view against integration time, and ranges."""
    from toolkit.evaluation.coverage import SENSORS, coverage_comparison, pattern_directions
    from toolkit.io.clouds import read_cloud

    if not inputs and sim_seconds is None:
        raise InputError("give --input NAME=FILE[:FOV] (repeatable) or --simulate SECONDS")
    if not 0 < resolution <= 10:
        raise InputError(f"--resolution: must be in (0, 10] degrees, got {resolution}")
    sensors: dict = {}
    ranges: dict = {}
    if sim_seconds is not None:
        if not 0 < sim_seconds <= 60:
            raise InputError(f"--simulate: must be in (0, 60] seconds, got {sim_seconds}")
        for s in SENSORS:
            t, d, fov = pattern_directions(s, sim_seconds, rpm=rpm if s == "rig" else None)
            sensors[s] = (d, t, fov)
    for spec in inputs:
        name, eq, rest = spec.partition("=")
        if not eq or not name or not rest:
            raise InputError(f"--input {spec!r}: expected NAME=FILE[:FOV]")
        path, _, fov_text = rest.partition(":")
        fov = _fov(fov_text or name)
        cloud = read_cloud(path)
        if "t" not in cloud.fields:
            raise InputError(f"{path}: needs a time column 't'")
        r = np.linalg.norm(cloud.xyz, axis=1)
        ok = r > 0
        if not np.allclose(r[ok], 1.0, atol=1e-3):
            ranges[name] = r
        sensors[name] = (cloud.xyz[ok], np.asarray(cloud.fields["t"], dtype=float)[ok], fov)
    res = coverage_comparison(sensors, resolution_deg=resolution, ranges=ranges)
    res.save(out)
    rows = []
    for k, v in res.sensors.items():
        s = v.summary()
        rows.append((f"{k}: covered after {s['duration_s']:.3g} s", f"{100 * s['final_coverage']:.1f} %"))
        rows.append((f"{k}: time to 90 %", s["time_to_90pct_s"]))
    for k, v in res.ranges.items():
        rows.append((f"{k}: max range [m]", v.get("max_m", float("nan"))))
    echo_table(rows, title=f"angular coverage ({resolution:g}° cells)")
    click.echo(f"wrote {Path(out) / 'coverage.json'}, coverage.csv, figures")
