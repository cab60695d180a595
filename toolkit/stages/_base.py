"""What every stage shares: the config base, the result base and the checked number types.

A stage (DESIGN.md §2) is one function ``run_<stage>(config) -> result``. Its config is a
pydantic model of file paths and options with the defaults in one place; it knows which of
its fields are inputs (``INPUTS``), whether its output is a file or a folder (``OUTPUT_KIND``)
and how to spell itself as one ``mirrorlidar`` command line (`StageConfig.cli_args`), which is
what ``stage.json`` records so the output can be made again. Its result carries its
statistics and the config that made it, saves itself (`StageResult.save`) and loads back
(`StageResult.load`), as evo's ``Result`` with its ``file_interface``.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from toolkit.errors import InputError
from toolkit.io.config_yaml import load_yaml_mapping, validation_error

#: A finite float (NaN and ±inf refused with the field's name).
Finite = Annotated[float, Field(allow_inf_nan=False)]
#: A finite float > 0.
PositiveFinite = Annotated[float, Field(gt=0, allow_inf_nan=False)]
#: A finite float >= 0.
NonNegativeFinite = Annotated[float, Field(ge=0, allow_inf_nan=False)]

#: Name of the record every stage writes into (or beside) its output.
STAGE_JSON = "stage.json"

C = TypeVar("C", bound="StageConfig")
R = TypeVar("R", bound="StageResult")


class StageConfig(BaseModel):
    """Base of every stage config: file paths + options, validated where they enter.

    Subclasses set ``COMMAND`` (the ``mirrorlidar`` words, e.g. ``("evaluate", "c2c")``),
    ``INPUTS`` (names of the fields that hold input paths: a path, a list of paths or None) and
    ``OUTPUT_KIND`` and implement `cli_args`.
    """

    model_config = ConfigDict(extra="forbid", validate_assignment=True)

    COMMAND: ClassVar[tuple[str, ...]] = ()
    INPUTS: ClassVar[tuple[str, ...]] = ()
    OUTPUT_KIND: ClassVar[Literal["file", "folder"]] = "folder"
    #: Inputs whose SHA-256 the stage computes itself (its result's ``input_sha256``), not the runner.
    SELF_HASHED: ClassVar[tuple[str, ...]] = ()

    output: Path | None = Field(None, description="Output file or folder; None computes in memory only.")
    allow_empty: bool = Field(False, description="Accept an empty or all-NaN result instead of failing.")

    # ------------------------------------------------------------------ inputs and the command line
    def self_hashed(self) -> tuple[str, ...]:
        """Input labels whose SHA-256 the stage computes itself (``SELF_HASHED`` unless it depends on the output)."""
        return self.SELF_HASHED

    def output_kind(self) -> Literal["file", "folder"]:
        """Whether this config's output is a file or a folder (``OUTPUT_KIND`` unless the stage decides)."""
        return self.OUTPUT_KIND

    def input_files(self) -> dict[str, Path]:
        """{label: path} of every input file this config names (labels `field` or `field[i]`)."""
        out: dict[str, Path] = {}
        for name in self.INPUTS:
            v = getattr(self, name)
            if v is None:
                continue
            if isinstance(v, (list, tuple)):
                for i, p in enumerate(v):
                    out[f"{name}[{i}]"] = Path(p)
            else:
                out[name] = Path(v)
        return out

    def extra_outputs(self) -> dict[str, Path]:
        """{label: path} of outputs besides the main one (e.g. an exported cloud); none by default."""
        return {}

    def cli_args(self) -> list[str]:
        """The arguments after ``mirrorlidar <COMMAND>`` that give this config, without ``-o``."""
        raise NotImplementedError

    def command(self, output: str | os.PathLike | None = None) -> list[str]:
        """argv of the one ``mirrorlidar`` command line that remakes this output (absolute paths)."""
        out = output if output is not None else self.output
        argv = ["mirrorlidar", *self.COMMAND, *self.cli_args()]
        if out is not None:
            argv += ["-o", str(Path(out).absolute())]
        if self.allow_empty:
            argv.append("--allow-empty")
        return argv

    # ----------------------------------------------------------------------------- construction
    @classmethod
    def build(cls: type[C], data: Mapping[str, Any], source: str = "options",
              names: dict[str, str] | None = None) -> C:
        """Validate `data`; a bad field becomes a one-line InputError ``SOURCE: field: msg``."""
        try:
            return cls.model_validate(dict(data))
        except ValidationError as exc:
            raise validation_error(exc, source, names) from None

    @classmethod
    def from_yaml(cls: type[C], path: str | os.PathLike, overrides: Mapping[str, Any] | None = None,
                  names: dict[str, str] | None = None) -> C:
        """A config from a YAML file with the same fields as the command's flags; `overrides` win.

        Relative paths in the file are relative to the file. Nested sections (e.g. ``sync``)
        are merged key by key with the overrides.
        """
        p = Path(path)
        data = load_yaml_mapping(p, "config")
        base = p.resolve().parent
        for name in cls.INPUTS + ("output",):
            if name in data and data[name] is not None:
                data[name] = _resolve(data[name], base)
        merged = _merge(data, dict(overrides or {}))
        unknown = sorted(set(data) - set(cls.model_fields))
        if unknown:
            raise InputError(f"{p}: {unknown[0]}: not a field of this stage's config "
                             f"(known: {', '.join(sorted(cls.model_fields))})")
        try:
            return cls.model_validate(merged)
        except ValidationError as exc:
            err_loc = exc.errors()[0].get("loc", ())
            in_file = bool(err_loc) and err_loc[0] in data and err_loc[0] not in (overrides or {})
            raise validation_error(exc, str(p) if in_file else "options", None if in_file else names) from None


def _resolve(v: Any, base: Path) -> Any:
    if isinstance(v, str):
        return str(base / v) if not os.path.isabs(v) else v
    if isinstance(v, list):
        return [_resolve(x, base) for x in v]
    return v


def _merge(a: dict, b: dict) -> dict:
    out = dict(a)
    for k, v in b.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def arg_path(p: str | os.PathLike) -> str:
    """A path as it goes into a recorded command line: absolute."""
    return str(Path(p).absolute())


def fmt_number(v: float | int) -> str:
    """A number as a command-line value that parses back to the same float (repr round-trips)."""
    return repr(float(v)) if isinstance(v, float) else str(v)


class StageResult:
    """Base of every stage result: the config that made it and its statistics.

    Subclasses implement `save` (write the result files into `path`, a file or a folder as the
    stage's ``OUTPUT_KIND`` says, returning the files written) and `_load` (read them back), and
    may override `is_empty`.
    """

    CONFIG: ClassVar[type[StageConfig]] = StageConfig

    def __init__(self, config: StageConfig, statistics: dict | None = None) -> None:
        self.config = config
        self.statistics: dict = statistics if statistics is not None else {}
        self.warnings: list[str] = []
        self.record: dict | None = None  # the stage.json once written or loaded
        self.saved: list[Path] | None = None  # files the stage wrote while computing (streamed outputs)
        self.input_sha256: dict[str, str] = {}  # digests of the config's SELF_HASHED inputs

    def save(self, path: str | os.PathLike) -> list[Path]:
        raise NotImplementedError

    def is_empty(self) -> bool:
        """True when the result holds no usable number (count 0, or every statistic NaN)."""
        count = self.statistics.get("count")
        if isinstance(count, (int, float)) and count == 0:
            return True
        nums = [v for v in self.statistics.values() if isinstance(v, float)]
        return bool(nums) and all(math.isnan(v) for v in nums)

    def empty_reason(self) -> str:
        return "the result is empty (no point counted)"

    @classmethod
    def load(cls: type[R], path: str | os.PathLike) -> R:
        """Read a saved result back: its stage.json (config) and its result files."""
        p = Path(path)
        record = read_stage_json(p, "folder" if p.is_dir() else "file")
        try:
            config = cls.CONFIG.model_validate(record["config"])
        except (KeyError, ValidationError) as exc:
            raise InputError(f"{p}: stage.json holds no valid {cls.CONFIG.__name__} ({exc})") from None
        res = cls._load(p, config)
        if not res.statistics:  # a result whose files hold no summary: the record's
            res.statistics = dict(record.get("statistics", {}))
        res.record = record
        res.warnings = list(record.get("warnings", []))
        return res

    @classmethod
    def _load(cls: type[R], path: Path, config: StageConfig) -> R:
        raise NotImplementedError


def stage_json_path(output: str | os.PathLike, kind: str) -> Path:
    """Where the record of an output lives: ``DIR/stage.json``, or ``STEM.stage.json`` beside a file."""
    p = Path(output)
    return p / STAGE_JSON if kind == "folder" else p.with_name(f"{p.stem}.{STAGE_JSON}")


def read_stage_json(output: str | os.PathLike, kind: str) -> dict:
    path = stage_json_path(output, kind)
    try:
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh)
    except FileNotFoundError:
        raise InputError(f"{path}: no stage record (not a stage output, or an incomplete one)") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not valid JSON (line {exc.lineno})") from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a JSON object")
    return data
