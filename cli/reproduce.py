"""`mirrorlidar reproduce [-o DIR] [--data DIR]`: every stage, then report.html + report.pdf."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from cli._stage import output_option
from toolkit.errors import InputError


def stages():
    """The steps of `reproduce` (reports.reproduce.STAGES; kept for benchmarks/bench_report.py)."""
    from reports.reproduce import STAGES

    return list(STAGES)


@click.command(name="reproduce")
@output_option("Folder for the stages' artefacts, report.html and report.pdf", dest="output", required=False,
               default="reports_out")
@click.option("--data", "data", type=click.Path(file_okay=False), default=None,
              help="Dataset folder (default: sample_data/, or a freshly simulated set when it is empty).")
@click.option("--simulate", is_flag=True, help="Simulate a fresh dataset into OUT/data instead of sample_data/.")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of a freshly simulated dataset.")
@click.option("--quick", is_flag=True, help="Shorter simulated runs (for smoke tests).")
@click.option("--no-pdf", is_flag=True, help="Write the HTML only.")
def command(output: str, data: str | None, simulate: bool, seed: int, quick: bool, no_pdf: bool) -> None:
    """Reproduce the paper's tables and figures: run every stage, then build the report.

    Each output folder gets the stage.json whose command remakes it. Steps whose inputs are
    not in the dataset are listed as not available in OUT/run.json and in the report's
    manifest; a step that fails is listed with its error and makes the command exit 1 after
    everything else was written. Nothing is faked.
    """
    from reports.reproduce import failures, reproduce

    if data is not None and not Path(data).is_dir():
        raise InputError(f"--data {data}: no such folder")
    if data is not None and simulate:
        raise InputError("--data and --simulate exclude each other")

    def show(entry: dict) -> None:
        msg = f" — {entry['message']}" if entry.get("message") else ""
        click.echo(f"  {entry['name']:<12} {entry['status']:<14} {entry['seconds']:7.1f} s{msg}", err=True)

    click.echo(f"reproduce into {output}", err=True)
    run_log, report = reproduce(output, data=data, simulate=simulate, seed=seed, quick=quick, pdf=not no_pdf,
                                on_stage=show)
    click.echo(f"sections: {', '.join(s.id for s in report.sections) or 'none'}")
    if report.not_run:
        click.echo(f"not run: {', '.join(n['id'] for n in report.not_run)}")
    click.echo(f"wrote {report.html}" + (f" and {report.pdf}" if report.pdf else "")
               + f" in {run_log['total_seconds']:.1f} s")
    failed = failures(run_log)
    if failed:
        for e in failed:
            click.echo(f"Error: stage {e['name']} failed: {e['message']}", err=True)
        sys.exit(1)
