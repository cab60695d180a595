"""Batches of one stage over many inputs (issue 20, item 3): `sync` of many captures, `project`
of many logs.

A command line names a batch when it gives several inputs, a glob pattern or a list file
(:func:`is_batch`); each input becomes one config and one task (``toolkit.parallel.map_tasks``:
this machine's cores, or a Dask cluster), writing what a single run writes into its own place
under the output folder (:func:`batch_outputs`). A failed input is caught in its task and
reported with a one-line reason (:func:`batch_task`), so the others finish; :func:`run_batch`
writes one combined JSON report of every input's record.
"""

from __future__ import annotations

import glob
import os
from collections.abc import Callable, Sequence
from pathlib import Path

from toolkit.errors import InputError, caused_by_interrupt
from toolkit.stages._base import StageConfig

_GLOB_CHARS = frozenset("*?[")


def is_batch(inputs: Sequence[str], list_file: str | None = None) -> bool:
    """Whether the command line names a batch: several inputs, a glob pattern or a list file
    (a single plain path keeps the single-input behaviour and its output file)."""
    return list_file is not None or len(inputs) > 1 or any(_GLOB_CHARS & set(str(c)) for c in inputs)


def expand_inputs(inputs: Sequence[str], list_file: str | None = None, what: str = "capture",
                  companion: str | None = "ENCODER") -> list[tuple[Path, Path | None]]:
    """(input, companion file or None) for every input named: plain paths as given, glob
    patterns expanded (sorted; one matching nothing is an error), and the lines of `list_file`:
    one input per line, optionally a tab and its companion file (a capture's encoder log; None:
    no companion column); blank lines and ``#`` comments skipped, relative paths relative to
    the list file."""
    out: list[tuple[Path, Path | None]] = []
    for c in inputs:
        if _GLOB_CHARS & set(str(c)) and not Path(c).exists():
            hits = sorted(glob.glob(str(c), recursive=True))
            if not hits:
                raise InputError(f"{c}: the pattern matches no {what}")
            out += [(Path(h), None) for h in hits]
        else:
            out.append((Path(c), None))
    if list_file is not None:
        lf = Path(list_file)
        try:
            text = lf.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise InputError(f"{lf}: cannot read the {what} list ({exc})") from None
        shape = f"'{what.upper()}'" + ("" if companion is None else f" or '{what.upper()}<TAB>{companion}'")
        for i, line in enumerate(text.splitlines(), 1):
            if not line.strip() or line.lstrip().startswith("#"):
                continue
            fields = [f.strip() for f in line.split("\t")]
            if len(fields) > (1 if companion is None else 2) or not fields[0]:
                raise InputError(f"{lf}:{i}: expected {shape}, got {line!r}")
            second = lf.parent / fields[1] if len(fields) == 2 and fields[1] else None
            out.append((lf.parent / fields[0], second))
    if not out:
        raise InputError(f"no {what} given")
    return out


def batch_names(inputs: Sequence[Path], what: str = "capture") -> list[str]:
    """A distinct name per input for its output folder: the file stems, or, where stems repeat
    (``synced/a/points.parquet``, ``synced/b/points.parquet``: a batch sync's outputs), the
    names of the folders they are in; an error naming two inputs when neither is distinct."""
    for names in ([c.stem for c in inputs], [c.absolute().parent.name for c in inputs]):
        if len(set(names)) == len(names) and all(names):
            return names
    seen: dict[str, Path] = {}
    for c in inputs:
        if c.stem in seen:
            raise InputError(f"{seen[c.stem]} and {c} share the name {c.stem!r} (and their folders do not tell "
                             f"them apart): each {what} of a batch writes into OUTPUT/<its name>/; rename one or "
                             "run them separately")
        seen[c.stem] = c
    raise AssertionError("unreachable: repeated names without a repeated stem")  # pragma: no cover


def batch_outputs(out_dir: Path, inputs: Sequence[Path], leaf: str, what: str = "capture") -> list[Path]:
    """``out_dir/<name>/<leaf>`` for each input, the names from :func:`batch_names`."""
    return [Path(out_dir) / n / leaf for n in batch_names(inputs, what)]


def one_line(exc: BaseException) -> str:
    """The reason a task failed, in one line (an InputError's own message, else its type too)."""
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    return text if isinstance(exc, InputError) and text else f"{type(exc).__name__}: {text}".rstrip(": ")


def batch_task(config: StageConfig, key: str, source: Path, run: Callable[[StageConfig], dict],
               blank: dict | None = None) -> dict:
    """One input of a batch (a task on the local pool or a Dask worker): ``run(config)`` (the
    stage into its output, returning the record's figures); any failure is caught and recorded
    as the input's one-line reason, so the other inputs finish. `key` names the input in the
    record, `blank` the figures a failed input records (None each); start and end are wall-clock
    (epoch) seconds, `worker` the process and thread."""
    import socket
    import threading
    import time

    t0 = time.time()
    # `name`: the input's output folder (OUTPUT/<name>/, `batch_outputs`), what the summary tables show
    rec: dict = {key: str(source), "name": Path(config.output).parent.name, "output": str(config.output),
                 "status": "ok", "reason": None, **(blank or {})}
    try:
        rec.update(run(config))
    except Exception as exc:  # reported per input (see docstring); Ctrl-C is not an Exception
        if caused_by_interrupt(exc):  # ... unless Python wrapped it in one: it stops the batch
            raise KeyboardInterrupt from exc
        rec.update(status="failed", reason=one_line(exc), output=None)
        folder = Path(config.output).parent if config.output is not None else None
        if folder is not None and folder.is_dir() and not any(folder.iterdir()):
            folder.rmdir()  # the stage left nothing in the input's folder: no empty output folder
    rec.update(start=t0, end=time.time(),
               worker=f"{socket.gethostname()}:{os.getpid()}:{threading.current_thread().name}")
    rec["seconds"] = round(rec["end"] - rec["start"], 3)
    return rec


class BatchResult:
    """The per-input records of a batch (input order) and where the combined report is."""

    def __init__(self, records: list[dict], report: Path, summary: dict) -> None:
        self.records, self.report, self.summary = records, report, summary

    @property
    def failed(self) -> list[dict]:
        return [r for r in self.records if r["status"] != "ok"]


def run_batch(task: Callable[[StageConfig], dict], configs: Sequence[StageConfig], report: Path, *,
              totals: Sequence[str] = (), what: str = "captures", scheduler: str | None = None,
              workers: int | None = None) -> BatchResult:
    """Run ``task(config)`` for every config as one task each and write the combined report
    `report` (JSON: a summary with the counts, the sums of the records' `totals` keys, the
    scheduler and the wall time, then every record). `task` must be a module-level function (a
    Dask cluster pickles it)."""
    import time

    from toolkit.io.atomic import write_json_atomic
    from toolkit.parallel import local_workers, map_tasks, scheduler_address

    t0 = time.time()
    records = map_tasks(task, list(configs), scheduler=scheduler, workers=workers)
    addr = scheduler_address(scheduler)
    summary = {what: len(records), "ok": sum(r["status"] == "ok" for r in records),
               "failed": sum(r["status"] != "ok" for r in records),
               **{k: sum(r.get(k) or 0 for r in records) for k in totals},
               "scheduler": addr or f"local threads ({workers or local_workers()})",
               "wall_time_s": round(time.time() - t0, 3)}
    Path(report).parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(Path(report), {"summary": summary, what: records})
    return BatchResult(records, Path(report), summary)
