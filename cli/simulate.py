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
    from toolkit.sim import livox
    from toolkit.sim.dataset import write_point_table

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
    write_point_table(output, {"t": t, "x": d[:, 0], "y": d[:, 1], "z": d[:, 2]})
    click.echo(f"wrote {len(t)} directions to {output}")


def _register_extensions() -> None:
    for info in pkgutil.iter_modules([str(Path(cli.__file__).parent)]):
        if info.name.startswith("simulate_"):
            mod = importlib.import_module(f"cli.{info.name}")
            if hasattr(mod, "command"):
                command.add_command(mod.command)


_register_extensions()
