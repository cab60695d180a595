"""`mirrorlidar calibrate CONFIG.yaml -o CALIB.json`: multi-view mirror calibration (eq. 13).

Calibration stations solve mirror plane, axis and their poses jointly; validation stations are
then registered with the calibration fixed (eq. 3) and reported separately. One line per
iteration on stderr (unless --quiet), a summary table at the end, the JSON written atomically.
"""

from __future__ import annotations

import math

import click
import numpy as np

from cli.common import echo_table, progress
from toolkit.errors import InputError


def _iteration_printer(quiet: bool, total: int):
    bar = progress(range(total), total=total, desc="calibrate", unit="it")

    def show(rec) -> None:
        next(bar, None)
        if not quiet:
            click.echo(f"{rec.stage:>20s}  it {rec.iteration:3d}  r={rec.radius_m:.2f} m  "
                       f"rms={rec.rms_m * 1000:7.2f} mm  n={rec.n_correspondences:7d}  "
                       f"step={rec.step:.1e}{'' if rec.accepted else '  (rejected)'}", err=True)

    return show


@click.command(name="calibrate")
@click.argument("config_path", metavar="CONFIG.yaml", type=click.Path(dir_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help="Calibration JSON to write.")
@click.option("--model", type=click.Choice(["physical", "paper"]), default=None,
              help="Mirror model (overrides the config's).")
@click.option("--compare-models", is_flag=True,
              help="Also fit the other mirror model and report which fits the data better.")
@click.option("--residual", type=click.Choice(["point_to_plane", "point_to_point"]), default=None,
              help="Residual (overrides the config's solver.residual).")
@click.option("--iterations", type=int, default=None, help="Iteration cap (overrides solver.iterations).")
@click.option("-q", "--quiet", is_flag=True, help="No per-iteration lines.")
def command(config_path: str, output: str, model: str | None, compare_models: bool, residual: str | None,
            iterations: int | None, quiet: bool) -> None:
    """Calibrate the mirror plane and rotation axis from static stations against a TLS cloud."""
    from toolkit.calibration import load_config
    from toolkit.calibration.optimise import ConvergenceError
    from toolkit.io.calibration_file import save_calibration

    config = load_config(config_path)
    updates = {}
    if residual is not None:
        updates["residual"] = residual
    if iterations is not None:
        if iterations < 1:
            raise InputError(f"--iterations: must be >= 1, got {iterations}")
        updates["iterations"] = iterations
    if updates:
        config.solver = config.solver.model_copy(update=updates)
    if model is not None:
        config.model = model
    total = config.solver.iterations * (1 + len(config.validation))
    try:
        fits = _fit(config, compare_models, quiet, total)
    except ConvergenceError as exc:
        raise click.ClickException(f"calibration did not converge: {exc}") from None
    result = fits[config.model]

    calib = result.to_calibration()
    if len(fits) > 1:
        better = min(fits, key=lambda k: fits[k].rms_m)
        comparison = {k: {"rms_m": r.rms_m, "n_correspondences": r.n_correspondences,
                          "iterations": r.iterations, "validation_rms_m": _validation_rms(r)}
                      for k, r in fits.items()}
        calib = type(calib).model_validate(calib.model_dump() | {"model_comparison": comparison | {"better": better}})
    save_calibration(output, calib)

    rows: list[tuple[str, object]] = [
        ("model", result.model),
        ("mirror plane", "[" + ", ".join(f"{v:.6f}" for v in result.mirror_plane) + "]"),
        ("axis py, pz (mm)", f"{result.axis[0] * 1000:.2f}, {result.axis[1] * 1000:.2f}"),
        ("axis fi, ka (deg)", f"{math.degrees(result.axis[2]):.4f}, {math.degrees(result.axis[3]):.4f}"),
        ("rms (mm)", f"{result.rms_m * 1000:.2f}"),
        ("correspondences", result.n_correspondences),
        ("iterations", f"{result.iterations}{'' if result.converged else ' (not converged)'}"),
        ("time (s)", f"{result.seconds:.1f}"),
    ]
    if result.initial_azimuth_rad is not None:
        rows.insert(1, ("initial azimuth, tilt (deg)",
                        f"{math.degrees(result.initial_azimuth_rad):.2f}, {result.initial_tilt_deg:.2f}"))
    for s in result.stations.values():
        tb = s.pose_tait_bryan
        rows.append((f"{s.name} ({s.role})", f"rms {s.rms_m * 1000:.2f} mm, n {s.n_correspondences}, "
                     f"xyz {tb[0]:.3f} {tb[1]:.3f} {tb[2]:.3f}"))
    if len(fits) > 1:
        for k, r in fits.items():
            rows.append((f"model {k}", f"rms {r.rms_m * 1000:.2f} mm, validation rms "
                         f"{_validation_rms(r) * 1000:.2f} mm"))
        rows.append(("better model", min(fits, key=lambda k: fits[k].rms_m)))
    echo_table(rows, title=f"calibration written to {output}")


def _fit(config, compare_models: bool, quiet: bool, total: int) -> dict:
    """{model: CalibrationResult}: the config's model, and the other one when comparing."""
    from toolkit.calibration import calibrate, problem_from_config
    from toolkit.calibration.pipeline import calibrate_problem

    if not compare_models:
        return {config.model: calibrate(config, _iteration_printer(quiet, total))}
    problem = problem_from_config(config)
    fits = {}
    for m in (config.model, "paper" if config.model == "physical" else "physical"):
        problem.model = m
        fits[m] = calibrate_problem(problem, config.solver, _iteration_printer(quiet, total))
    return fits


def _validation_rms(result) -> float:
    """Pooled RMS of the validation stations (NaN without any)."""
    vs = result.validation_stations()
    n = sum(s.n_correspondences for s in vs)
    if n == 0:
        return float("nan")
    return float(np.sqrt(sum(s.rms_m**2 * s.n_correspondences for s in vs) / n))
