"""`mirrorlidar reproduce [--out DIR] [--data DIR]`: every stage, then report.html + report.pdf."""

from __future__ import annotations

from pathlib import Path

import click

from toolkit.errors import InputError


def stages():
    """The stages of `reproduce`: reports.reproduce.STAGES plus mapping, whose driver is
    `mirrorlidar map`'s own (cli/map.py), called in process."""
    from reports.reproduce import STAGES, mapping_stage, with_stage

    try:
        from cli.map import load_config, run_map
    except ImportError:
        return list(STAGES)
    return with_stage(mapping_stage(load_config, run_map), before="c2c")


@click.command(name="reproduce")
@click.option("--out", "out", type=click.Path(file_okay=False), default="reports_out", show_default=True,
              help="Folder for the stages' artefacts, report.html and report.pdf.")
@click.option("--data", "data", type=click.Path(file_okay=False), default=None,
              help="Dataset folder (default: sample_data/, or a freshly simulated set when it is empty).")
@click.option("--simulate", is_flag=True, help="Simulate a fresh dataset into OUT/data instead of sample_data/.")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of a freshly simulated dataset.")
@click.option("--quick", is_flag=True, help="Shorter simulated runs (for smoke tests).")
@click.option("--no-pdf", is_flag=True, help="Write the HTML only.")
def command(out: str, data: str | None, simulate: bool, seed: int, quick: bool, no_pdf: bool) -> None:
    """Reproduce the paper's tables and figures: run every available stage, then build the report.

    Stages that are not available (module not built, inputs not in the dataset) or that fail
    are listed in OUT/run.json and in the report's manifest; nothing is faked.
    """
    from reports.reproduce import reproduce

    if data is not None and not Path(data).is_dir():
        raise InputError(f"--data {data}: no such folder")
    if data is not None and simulate:
        raise InputError("--data and --simulate exclude each other")

    def show(entry: dict) -> None:
        msg = f" — {entry['message']}" if entry.get("message") else ""
        click.echo(f"  {entry['name']:<12} {entry['status']:<14} {entry['seconds']:7.1f} s{msg}", err=True)

    click.echo(f"reproduce into {out}", err=True)
    run_log, report = reproduce(out, data=data, simulate=simulate, seed=seed, quick=quick, pdf=not no_pdf,
                                on_stage=show, stages=stages())
    click.echo(f"sections: {', '.join(s.id for s in report.sections) or 'none'}")
    if report.not_run:
        click.echo(f"not run: {', '.join(n['id'] for n in report.not_run)}")
    click.echo(f"wrote {report.html}" + (f" and {report.pdf}" if report.pdf else "")
               + f" in {run_log['total_seconds']:.1f} s")
