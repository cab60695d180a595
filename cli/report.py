"""`mirrorlidar report RUN_DIR`: build report.html + report.pdf from a run's artefacts."""

from __future__ import annotations

from pathlib import Path

import click

from cli._stage import output_option
from toolkit.errors import InputError


@click.command(name="report")
@click.argument("run_dir", type=click.Path(file_okay=False))
@output_option("Folder for report.html/report.pdf (default: RUN_DIR).", dest="out_dir", required=False)
@click.option("--no-pdf", is_flag=True, help="Write the HTML only.")
@click.option("--title", default="mirrorlidar report", show_default=True, help="Title of the report.")
@click.option("--max-render-points", type=int, default=400_000, show_default=True,
              help="Points drawn per 3-D render (subsampled deterministically).")
def command(run_dir: str, out_dir: str | None, no_pdf: bool, title: str, max_render_points: int) -> None:
    """Build a report from the artefacts a run left in RUN_DIR.

    Every stage whose artefacts are found (health JSON, calibration JSON, table.csv, c2c.json,
    dem.json, graph.json, trajectory_tum.txt, ...) contributes a section; the others are listed
    as not run. Nothing is recomputed.
    """
    from reports.build import build_report

    root = Path(run_dir)
    if not root.is_dir():
        raise InputError(f"{run_dir}: no such folder")
    if max_render_points < 1000:
        raise InputError(f"--max-render-points: must be at least 1000, got {max_render_points}")
    result = build_report(root, out_dir, pdf=not no_pdf, title=title, max_render_points=max_render_points)
    if not result.sections:
        click.echo(f"warning: no stage artefacts found under {run_dir}", err=True)
    click.echo(f"sections: {', '.join(s.id for s in result.sections) or 'none'}")
    if result.not_run:
        click.echo(f"not run: {', '.join(n['id'] for n in result.not_run)}")
    click.echo(f"wrote {result.html}" + (f" and {result.pdf}" if result.pdf else "") + f" ({result.seconds:.1f} s)")
