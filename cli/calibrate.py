"""`mirrorlidar calibrate CONFIG.yaml -o CALIB.json`: multi-view mirror calibration (eq. 13).

Calibration stations solve mirror plane, axis and their poses jointly; validation stations are
then registered with the calibration fixed (eq. 3) and reported separately. One line per
iteration on stderr (unless --quiet), a summary table at the end. The stage is
`toolkit.stages.calibrate.run_calibrate`; `-o DIR` writes calib_<model>.json per fitted model.
"""

from __future__ import annotations

import math

import click

from cli._stage import build_config, stage_options
from cli.common import echo_table, progress
from toolkit.stages.calibrate import CalibrateConfig, run_calibrate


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
@click.argument("calibration_config", metavar="CONFIG.yaml", required=False, type=click.Path(dir_okay=False))
@click.option("--model", type=click.Choice(["physical", "paper"]), default=None,
              help="Mirror model (overrides the config's).")
@click.option("--compare-models", is_flag=True, default=None,
              help="Also fit the other mirror model and report which fits the data better.")
@click.option("--residual", type=click.Choice(["point_to_plane", "point_to_point"]), default=None,
              help="Residual (overrides the config's solver.residual).")
@click.option("--iterations", type=int, default=None, help="Iteration cap (overrides solver.iterations).")
@click.option("--residuals", is_flag=True, default=None,
              help="Also write each model's per-point residuals against the ground truth (Parquet).")
@click.option("-q", "--quiet", is_flag=True, help="No per-iteration lines.")
@stage_options("Calibration JSON to write (.json), or a folder for calib_<model>.json of every fitted model.")
def command(calibration_config, model, compare_models, residual, iterations, residuals, quiet, output, config_file,
            allow_empty) -> None:
    """Calibrate the mirror plane and rotation axis from static stations against a TLS cloud."""
    from toolkit.calibration.optimise import ConvergenceError

    values = {"calibration_config": calibration_config, "model": model, "compare_models": compare_models,
              "residual": residual, "iterations": iterations, "residuals": residuals, "output": output,
              "allow_empty": allow_empty}
    cfg = build_config(CalibrateConfig, config_file, values, {"calibration_config": "CONFIG.yaml"})
    core = cfg.core_config()
    total = core.solver.iterations * (1 + len(core.validation)) * len(cfg.models(core.model))
    try:
        res = run_calibrate(cfg, _iteration_printer(quiet, total))
    except ConvergenceError as exc:
        raise click.ClickException(f"calibration did not converge: {exc}") from None
    result = res.fits[res.model]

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
    if len(result.encoder_harmonics):  # issue 17: harmonics, pose search, observability
        rows.append(("encoder harmonics a1 b1 .. (deg)", " ".join(f"{math.degrees(v):.4f}" for v in
                                                                  result.encoder_harmonics)))
        eff = result.harmonics_effect
        if eff and eff.get("rms_with_m") is not None and eff.get("rms_without_m") is not None:
            rows.append(("  residual with / without", f"{eff['rms_with_m'] * 1e3:.2f} / {eff['rms_without_m'] * 1e3:.2f} "
                         f"mm (mirror, poses fixed); points moved {eff['moved_rms_m'] * 1e3:.2f} mm RMS"))
    for name, srch in result.pose_searches.items():
        rows.append((f"pose search {name}", f"{srch.hypotheses} hypotheses, score {srch.score:.3f}, "
                     f"margin {srch.margin:.3f}"))
        if srch.floor is not None:  # the mirror azimuth from the stations' floors
            rows.append(("  floor azimuth", f"{srch.floor['azimuth_deg']:.1f} deg, floor share "
                         f"{srch.floor['share']:.2f}{'' if srch.floor['used'] else ' (not decisive: not used)'}"))
        for st_name, st in srch.stations.items():
            g = st.global_search
            if g is not None and g.get("method") == "upright":  # no initial pose: found from nothing
                rows.append((f"  {st_name} found", f"{g['candidates']} candidates, share off the floor "
                             f"{g['best_score']:.3f}, runner-up margin {g['margin']:.3f}"))
    if result.observability is not None:
        obs = result.observability
        if obs.condition_number is not None:
            rows.append(("condition number", f"{obs.condition_number:.3g}"))
        for w in obs.warnings:
            rows.append(("warning", w))
    if len(res.fits) > 1:
        for k, s in res.statistics["models"].items():
            rows.append((f"model {k}", f"rms {s['rms_m'] * 1000:.2f} mm, validation rms "
                         f"{s['validation_rms_m'] * 1000:.2f} mm"))
        rows.append(("better model", res.statistics["better"]))
    echo_table(rows, title=f"calibration written to {cfg.output}")
