"""Stage ``sync``: a raw capture -> point table with repaired times and mirror angles (§4, Fig. 7).

The options of the synchroniser are its own pydantic model, `toolkit.sync.SyncConfig`, held
as is in the ``sync`` field (the command line's flags are generated from it, so its defaults
live in one place). `toolkit.sync.sync_capture` streams the points into ``OUTPUT.parquet`` and
writes ``OUTPUT.health.json`` and ``OUTPUT.timing.parquet`` beside it; all three are written in
the stage's temporary folder and appear together, with ``OUTPUT.stage.json`` last.

Batch (issue 20): :func:`run_sync_batch` runs many captures, one task each on this machine's
cores or a Dask cluster (:mod:`toolkit.parallel`), each into ``OUT/<capture stem>/points.parquet``
exactly as a single run would write it, and one combined report ``OUT/batch_health.json``;
a capture that fails is recorded with its one-line reason and the others finish.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import ClassVar, Literal

from pydantic import Field, field_validator

from toolkit.stages._base import Finite, StageConfig, StageResult, arg_path, fmt_number
from toolkit.stages._runner import execute
from toolkit.stages.project import footer_digests
from toolkit.sync import SyncConfig

#: How a SyncConfig field is spelled on the command line when not `--field-name`, with the
#: factor from the field's unit to the option's (the documented `--max-gap-ms`).
OPTION_NAMES: dict[str, tuple[str, float]] = {"max_gap_s": ("--max-gap-ms", 1e3)}


class SyncStageConfig(StageConfig):
    """Inputs and options of ``mirrorlidar sync``."""

    COMMAND: ClassVar[tuple[str, ...]] = ("sync",)
    INPUTS: ClassVar[tuple[str, ...]] = ("capture", "encoder")
    OUTPUT_KIND: ClassVar[Literal["file", "folder"]] = "file"
    #: Inputs whose SHA-256 the sync writer computes itself (stored in the Parquet footer).
    SELF_HASHED: ClassVar[tuple[str, ...]] = ("capture", "encoder")

    capture: Path = Field(description="Raw capture: pcap/pcapng, LVX (+ encoder) or a bag (+ encoder).")
    encoder: Path | None = Field(None, description="Encoder log (pcap or raw .enc) for LVX or bag captures.")
    sync: SyncConfig = Field(default_factory=SyncConfig, description="Synchroniser options (toolkit.sync.SyncConfig).")
    livox_port: int = Field(56001, ge=1, le=65535, description="UDP port of the Livox stream.")
    encoder_port: int = Field(10001, ge=1, le=65535, description="UDP port of the encoder stream.")
    by: Literal["dst", "src"] = Field("dst", description="Demultiplex streams by destination or source port.")
    lvx_start_s: Finite | None = Field(None, description="Host time (s) of the first LVX frame.")
    topic: str | None = Field(None, description="CustomMsg topic of a bag capture.")
    compression: str = Field("fast", description="Parquet codec (toolkit.io.tables.CODECS).")

    @field_validator("compression")
    @classmethod
    def _codec(cls, v: str) -> str:
        from toolkit.io.tables import CODECS

        if v not in CODECS:
            raise ValueError(f"unknown codec {v!r} (use one of {', '.join(CODECS)})")
        return v

    @field_validator("output")
    @classmethod
    def _parquet(cls, v: Path | None) -> Path | None:
        if v is not None and Path(v).suffix.lower() != ".parquet":
            raise ValueError("the sync output must be a .parquet point table")
        return v

    def reader_options(self) -> dict:
        opts: dict = {"livox_port": self.livox_port, "encoder_port": self.encoder_port, "by": self.by}
        if self.lvx_start_s is not None:
            opts["lvx_start"] = self.lvx_start_s
        if self.topic is not None:
            opts["topic"] = self.topic
        return opts

    def cli_args(self) -> list[str]:
        args = [arg_path(self.capture)]
        if self.encoder is not None:
            args += ["--encoder", arg_path(self.encoder)]
        defaults = SyncConfig()
        for name in SyncConfig.model_fields:
            if name == "allow_empty":  # the stage's own --allow-empty sets it
                continue
            v = getattr(self.sync, name)
            if v == getattr(defaults, name):
                continue
            opt, factor = OPTION_NAMES.get(name, ("--" + name.replace("_", "-"), 1.0))
            if isinstance(v, bool):
                args.append(opt if v else "--no-" + opt[2:])
            elif isinstance(v, float):
                args += [opt, fmt_number(v * factor)]
            else:
                args += [opt, str(v)]
        for name in ("livox_port", "encoder_port", "by", "compression"):
            v = getattr(self, name)
            if v != type(self).model_fields[name].default:
                args += ["--" + name.replace("_", "-"), str(v)]
        if self.lvx_start_s is not None:
            args += ["--lvx-start-s", fmt_number(self.lvx_start_s)]
        if self.topic is not None:
            args += ["--topic", self.topic]
        return args


class SyncStageResult(StageResult):
    """The written point table, its sidecars and the capture-health summary."""

    CONFIG = SyncStageConfig

    def __init__(self, config: SyncStageConfig, statistics: dict, health: dict, points: Path) -> None:
        super().__init__(config, statistics)
        self.health, self.points = health, points

    def is_empty(self) -> bool:
        return self.statistics["points_written"] == 0

    def empty_reason(self) -> str:
        return (f"{self.config.capture}: no point was synchronised (check --livox-port/--encoder-port/--by "
                "and the capture's streams)")

    @classmethod
    def _load(cls, path: Path, config: StageConfig) -> SyncStageResult:
        from toolkit.sync.run import sidecar_paths

        health_path, _ = sidecar_paths(path)
        health = json.loads(Path(health_path).read_text(encoding="utf-8"))
        return cls(config, _statistics(health), health, path)  # type: ignore[arg-type]


def _statistics(health: dict) -> dict:
    lv = health.get("livox", {})
    return {"points_written": lv.get("points_written", 0), "packets": lv.get("packets"), "drops": lv.get("drops"),
            "reorders": lv.get("reorders"), "points_no_angle": lv.get("points_no_angle"),
            "points_kept_fraction": lv.get("points_kept_fraction")}


def run_sync(config: SyncStageConfig, progress=None) -> SyncStageResult:
    """Ingest + timestamp repair + angle association into ``config.output`` (a .parquet table)."""
    from toolkit.errors import InputError
    from toolkit.io.atomic import write_json_atomic
    from toolkit.sync import sync_capture
    from toolkit.sync.run import sidecar_paths

    if config.output is None:
        raise InputError("sync streams its points into a file: give an output (.parquet)")

    def compute(out: Path | None) -> SyncStageResult:
        res = sync_capture(config.capture, out, config.sync, encoder_log=config.encoder, progress=progress,
                           compression=config.compression, **config.reader_options())
        health = dict(res.health)
        health["points"] = str(Path(config.output).absolute())  # the final name, not the temporary one
        health_path, _ = sidecar_paths(out)
        write_json_atomic(health_path, health)
        result = SyncStageResult(config, _statistics(health), health, Path(config.output))
        result.saved = [Path(out), Path(health_path), res.timing_path]
        result.input_sha256 = footer_digests(Path(out))
        return result

    return execute(config, compute)


# ------------------------------------------------------------------------------------ batch sync
#: Names inside a batch output folder: ``OUT/<capture stem>/points.parquet`` (with the
#: single-capture sidecars beside it: points.health.json, points.timing.parquet,
#: points.stage.json) and the combined report ``OUT/batch_health.json``.
BATCH_POINTS = "points.parquet"
BATCH_REPORT = "batch_health.json"
def expand_captures(captures: Sequence[str], list_file: str | None = None) -> list[tuple[Path, Path | None]]:
    """(capture, encoder or None) for every capture named (`toolkit.stages.batch.expand_inputs`:
    globs expanded, a list file's lines are CAPTURE or CAPTURE<TAB>ENCODER)."""
    from toolkit.stages.batch import expand_inputs

    return expand_inputs(captures, list_file, "capture", "ENCODER")


def batch_outputs(out_dir: Path, captures: Sequence[Path]) -> list[Path]:
    """``out_dir/<capture stem>/points.parquet`` for each capture (`toolkit.stages.batch.batch_names`:
    where stems repeat, the captures' folder names)."""
    from toolkit.stages import batch

    return batch.batch_outputs(out_dir, captures, BATCH_POINTS, "capture")


def _synced(config: SyncStageConfig) -> dict:
    res = run_sync(config)
    s = res.statistics
    return {"points": s["points_written"], "drops": s["drops"], "points_no_angle": s["points_no_angle"],
            "warnings": list(res.warnings)}


def sync_task(config: SyncStageConfig) -> dict:
    """One capture of a batch (`toolkit.stages.batch.batch_task`): `run_sync` into its output,
    its points, drops and points without angle recorded; a failure is the capture's one-line
    reason, and the other captures finish."""
    from toolkit.stages.batch import batch_task

    return batch_task(config, "capture", config.capture, _synced,
                      blank={"points": None, "drops": None, "points_no_angle": None})


def run_sync_batch(configs: Sequence[SyncStageConfig], report: Path, *, scheduler: str | None = None,
                   workers: int | None = None):
    """Run every config's capture as one task (``toolkit.parallel.map_tasks``: this machine's
    cores, or the Dask cluster at `scheduler` / ``$DASK_SCHEDULER_ADDRESS``) and write the
    combined health report `report` (JSON): per capture status, points, drops, reason, timing."""
    from toolkit.stages.batch import run_batch

    return run_batch(sync_task, configs, report, totals=("points", "drops"), what="captures",
                     scheduler=scheduler, workers=workers)
