"""`mirrorlidar simulate ...`: synthetic rig data with truth (see toolkit.sim).

Other modules add subcommands to this group without editing it: any module
`cli/simulate_<name>.py` exposing a click `command` is registered (e.g. `cli/simulate_mapping.py`
provides `simulate mapping`).
"""

from __future__ import annotations

import importlib
import pkgutil
from pathlib import Path

import click

import cli
from cli._stage import output_option
from toolkit.errors import InputError


@click.group(name="simulate")
def command() -> None:
    """Simulate the rig (Livox Mid-40 + spinning mirror), scenes and reference data with truth."""


@command.command(name="livox-pattern")
@click.option("--seconds", type=float, default=1.0, show_default=True, help="Duration to simulate.")
@click.option("--fit-to", type=click.Path(dir_okay=False), default=None,
              help="Real Mid-40 cloud whose off-axis angles the wedge angles are fitted to.")
@click.option("-o", "--output", "output", required=True, type=click.Path(dir_okay=False),
              help="Output .parquet with columns t, x, y, z (unit directions).")
def livox_pattern_cmd(seconds: float, fit_to: str | None, output: str) -> None:
    """Unit ray directions of the bare Livox Mid-40 (Risley prisms, 100 000 points/s)."""
    from toolkit.io.tables import write_table
    from toolkit.sim import livox

    if not output.endswith(".parquet"):
        raise InputError(f"{output}: output must be a .parquet file")
    if not 0 < seconds <= 3600:
        raise InputError(f"--seconds: must be in (0, 3600], got {seconds}")
    params = None
    if fit_to is not None:
        from toolkit.io.clouds import read_cloud

        xyz = read_cloud(fit_to).xyz
        xyz = xyz[(xyz ** 2).sum(axis=1) > 0.01]
        if len(xyz) < 1000:
            raise InputError(f"{fit_to}: needs at least 1000 non-zero points to fit the wedge angles")
        params, ks = livox.fit_wedge_angles(livox.off_axis_deg(xyz))
        click.echo(f"fitted wedge angles {params.wedge1_deg:.4f}° {params.wedge2_deg:.4f}° (KS {ks:.4f})")
    t, d = livox.livox_pattern(seconds, params=params)
    write_table(output, {"t": t, "x": d[:, 0], "y": d[:, 1], "z": d[:, 2]})
    click.echo(f"wrote {len(t)} directions to {output}")


def _check_seconds(seconds: float, name: str = "--seconds", limit: float = 3600.0) -> None:
    if not 0 < seconds <= limit:
        raise InputError(f"{name}: must be in (0, {limit:g}], got {seconds}")


@command.command(name="capture")
@click.option("--scene", type=click.Choice(["parking", "npp", "terrain"]), default="parking", show_default=True,
              help="Simulated scene: parking garage, NPP hall or open terrain.")
@click.option("--seconds", type=float, default=2.0, show_default=True, help="Capture length.")
@click.option("--rpm", type=float, default=100.0, show_default=True, help="Mirror speed, 1-200 RPM.")
@click.option("--seed", type=int, default=0, show_default=True, help="Random seed (the same seed gives the same bytes).")
@click.option("--data-type", type=click.Choice(["0", "1"]), default="0", show_default=True,
              help="Livox point format: 0 Cartesian, 1 spherical.")
@click.option("--pre-lock", type=float, default=0.0, show_default=True,
              help="Seconds at the start before the Livox locks to PPS (timestamp_type 0).")
@click.option("--drift-ppm", type=float, default=25.0, show_default=True, help="Livox clock drift.")
@click.option("--drop", type=float, default=2e-4, show_default=True, help="Packet drop probability.")
@click.option("--duplicate", type=float, default=1e-4, show_default=True, help="Packet duplicate probability.")
@click.option("--jitter-us", type=float, default=250.0, show_default=True, help="Mean extra network delay.")
@click.option("--unhomed", is_flag=True, help="Start before homing (counts arbitrary until the zero pulse).")
@click.option("--lvx", is_flag=True, help="Also write capture.lvx (LVX v1.1, Livox packets only).")
@click.option("--csv", "csv_log", is_flag=True, help="Also write capture.csv (reference CSV log).")
@click.option("--station", default=None, help="Parking scene: stand at this station (s1-s5; default s2).")
@output_option("Output folder.")
def capture_cmd(scene: str, seconds: float, rpm: float, seed: int, data_type: str, pre_lock: float,
                drift_ppm: float, drop: float, duplicate: float, jitter_us: float, unhomed: bool, lvx: bool,
                csv_log: bool, station: str | None, out: str) -> None:
    """A raw rig capture: capture.pcap (Livox + encoder UDP) + truth.parquet + manifest.json."""
    from cli.common import echo_table
    from toolkit.sim.capture import simulate_capture
    from toolkit.sim.rig import RigConfig

    _check_seconds(seconds)
    if not 1.0 <= rpm <= 200.0:
        raise InputError(f"--rpm: must be in [1, 200], got {rpm}")
    for name, p in (("--drop", drop), ("--duplicate", duplicate)):
        if not 0.0 <= p < 1.0:
            raise InputError(f"{name}: probability must be in [0, 1), got {p}")
    if pre_lock < 0 or jitter_us < 0:
        raise InputError("--pre-lock/--jitter-us: must be non-negative")
    pose = None
    if station is not None:
        from toolkit.geometry.tait_bryan import pose_from_tait_bryan
        from toolkit.sim.scenes import PARKING_STATIONS

        if scene != "parking" or station not in PARKING_STATIONS:
            raise InputError(f"--station: {station!r} is not a station of scene {scene!r} "
                             f"(parking has {', '.join(PARKING_STATIONS)})")
        pose = pose_from_tait_bryan(PARKING_STATIONS[station])
    rig = RigConfig(data_type=int(data_type), homed=not unhomed)
    rig.clock.pps_lock_s = pre_lock
    rig.clock.livox_drift_ppm = drift_ppm
    rig.network.drop_prob, rig.network.duplicate_prob = drop, duplicate
    rig.network.jitter_s = jitter_us * 1e-6
    import sys

    from tqdm import tqdm

    bar = tqdm(total=int(seconds * 100_000), desc="capture", unit="pt", disable=not sys.stderr.isatty(),
               leave=False, dynamic_ncols=True)

    def step(done: int, total: int) -> None:
        bar.total = total
        bar.update(done - bar.n)

    stats = simulate_capture(out, scene, seconds, rpm, seed, rig, pose=pose, lvx=lvx, csv=csv_log, progress=step)
    bar.close()
    echo_table([(k, v) for k, v in stats.items()], title=f"capture written to {out}")


def _stepper(total: int, desc: str):
    """A callback advancing a progress bar by one step per call."""
    from cli.common import progress

    it = progress(range(total), total=total, desc=desc, unit="step")
    return lambda _msg=None: next(it, None)


@command.command(name="calibration")
@click.option("--seconds", type=float, default=5.0, show_default=True, help="Capture length per station.")
@click.option("--decimate", type=int, default=1, show_default=True, help="Keep every k-th point in the logs.")
@click.option("--tls-step-deg", type=float, default=0.2, show_default=True, help="TLS angular step.")
@click.option("--gt-voxel", type=float, default=0.03, show_default=True, help="Ground-truth voxel size (m).")
@click.option("--rpm", type=float, default=100.0, show_default=True, help="Mirror speed, 1-200 RPM.")
@click.option("--pcap/--no-pcap", default=True, show_default=True, help="Also write each station's raw pcap.")
@click.option("--e57/--no-e57", default=True, show_default=True, help="Also write the ground truth as E57.")
@click.option("--seed", type=int, default=0, show_default=True, help="Random seed (the same seed gives the same bytes).")
@output_option("Output folder.")
def calibration_cmd(seconds: float, decimate: int, tls_step_deg: float, gt_voxel: float, rpm: float, pcap: bool,
                    e57: bool, seed: int, out: str) -> None:
    """The 5-station calibration experiment: station CSV logs, gt.pcd, calib.yaml, features.yaml, truth.json."""
    from cli.common import echo_table
    from toolkit.sim.calibration_dataset import CalibrationDatasetConfig, simulate_calibration

    _check_seconds(seconds, limit=600.0)
    if decimate < 1:
        raise InputError(f"--decimate: must be >= 1, got {decimate}")
    if not 0.01 <= tls_step_deg <= 2.0:
        raise InputError(f"--tls-step-deg: must be in [0.01, 2], got {tls_step_deg}")
    if gt_voxel < 0:
        raise InputError(f"--gt-voxel: must be >= 0, got {gt_voxel}")
    if not 1.0 <= rpm <= 200.0:
        raise InputError(f"--rpm: must be in [1, 200], got {rpm}")
    cfg = CalibrationDatasetConfig(seconds_per_station=seconds, decimate=decimate, tls_step_deg=tls_step_deg,
                                   gt_voxel_m=gt_voxel, write_pcap=pcap, write_e57=e57, rpm=rpm)
    res = simulate_calibration(out, seed=seed, cfg=cfg, progress=_stepper(6, "calibration"))
    rows = [(f"{k} points", v["points"]) for k, v in res["stations"].items()] + [("gt points", res["gt_points"])]
    echo_table(rows, title=f"calibration experiment written to {out}")


@command.command(name="dem")
@click.option("--cell", type=float, default=1.0, show_default=True, help="DEM cell size (m).")
@click.option("--als-density", type=float, default=2.0, show_default=True, help="ALS points per m².")
@click.option("--rig-seconds", type=float, default=3.0, show_default=True, help="Rig capture length.")
@click.option("--seed", type=int, default=0, show_default=True, help="Random seed (the same seed gives the same bytes).")
@output_option("Output folder.")
def dem_cmd(cell: float, als_density: float, rig_seconds: float, seed: int, out: str) -> None:
    """Terrain DEM (1 m GeoTIFF, EPSG:2180, gaps under roofs/trees), ALS-like cloud, rig cloud."""
    from cli.common import echo_table
    from toolkit.sim.dem import DemDatasetConfig, simulate_dem

    if not 0.25 <= cell <= 10.0:
        raise InputError(f"--cell: must be in [0.25, 10] m, got {cell}")
    if not 0.0 < als_density <= 20.0:
        raise InputError(f"--als-density: must be in (0, 20], got {als_density}")
    _check_seconds(rig_seconds, "--rig-seconds", 120.0)
    res = simulate_dem(out, seed=seed, cfg=DemDatasetConfig(cell_m=cell, als_density_per_m2=als_density,
                                                            rig_seconds=rig_seconds))
    echo_table(list(res.items()), title=f"DEM data set written to {out}")


@command.command(name="sample")
@click.option("--seed", type=int, default=0, show_default=True, help="Random seed (the same seed gives the same bytes).")
@output_option("Output folder.", default="sample_data")
def sample_cmd(seed: int, out: str) -> None:
    """Regenerate the small committed sample data set (same seed, same bytes)."""
    from toolkit.sim.sample import simulate_sample

    simulate_sample(out, seed=seed, progress=_stepper(4, "sample"))
    click.echo(f"sample data written to {out}")


def _register_extensions() -> None:
    for info in pkgutil.iter_modules([str(Path(cli.__file__).parent)]):
        if info.name.startswith("simulate_"):
            mod = importlib.import_module(f"cli.{info.name}")
            if hasattr(mod, "command"):
                command.add_command(mod.command)


_register_extensions()
