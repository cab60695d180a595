"""Running a stage into its output: the guards and the record every stage output shares.

`execute(config, compute)` is how every ``run_<stage>`` writes (DESIGN.md §4, issue 18):

1. refuses an output that resolves to one of the inputs (same path, a symlink or a hard link
   to it: resolved paths and ``st_dev``/``st_ino`` compared), before anything is written and
   again for every file at commit;
2. removes what a killed earlier run on the same output left (temporary folders and ``.part``
   files beside it);
3. computes into a temporary folder beside the output (same file system) while the inputs'
   SHA-256 are computed in a background thread (hashlib releases the GIL);
4. refuses an empty or all-NaN result unless the config allows it (``allow_empty``);
5. writes ``stage.json`` (command line, resolved config, inputs' SHA-256, versions, wall time,
   statistics, warnings) and moves the result in: a new folder is one rename; into an existing
   one the files are moved with ``stage.json`` last, the earlier record removed first, so a
   folder without a record is an incomplete output.

With ``config.output`` None the stage runs in memory and nothing is written.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import logging
import os
import shutil
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from importlib import metadata
from pathlib import Path
from typing import TypeVar

from toolkit.errors import InputError
from toolkit.io.atomic import _alive, _umask, interrupts_deferred, remove_stale_parts, write_json_atomic
from toolkit.stages._base import STAGE_JSON, StageConfig, StageResult, read_stage_json, stage_json_path

log = logging.getLogger(__name__)

R = TypeVar("R", bound=StageResult)

#: Distributions whose versions go into stage.json (those not installed are left out).
VERSIONED = ("mirrorlidar", "numpy", "scipy", "pydantic", "pyarrow", "open3d", "kiss-icp", "gtsam", "evo",
             "laspy", "rasterio", "pyproj", "rosbags", "dpkt", "numba")
TMP_TAG = ".stage-"
EXTRA_DIR = ".extra"


def versions() -> dict[str, str]:
    """Installed versions of the distributions the stages use (read from metadata, not imported)."""
    out = {}
    for name in VERSIONED:
        with contextlib.suppress(metadata.PackageNotFoundError):
            out[name] = metadata.version(name)
    return out


def _same_file(a: Path, b: Path) -> bool:
    """a and b are one file: equal resolved paths, or the same inode (hard link, symlink, bind)."""
    try:
        if a.resolve() == b.resolve():
            return True
        sa, sb = os.stat(a), os.stat(b)
    except (OSError, RuntimeError):
        return False
    return (sa.st_dev, sa.st_ino) == (sb.st_dev, sb.st_ino)


def refuse_inputs(outputs: list[Path], inputs: dict[str, Path], what: str = "output") -> None:
    """InputError (one line) if an output path is one of the inputs."""
    for out in outputs:
        for label, inp in inputs.items():
            if _same_file(out, inp):
                raise InputError(f"{out}: the {what} is the input {label} ({inp}); refusing to write over an input")


def _tmp_prefix(final: Path) -> str:
    """Prefix of this process's temporary folder for `final`; the pid tells a live run from a dead one."""
    return f".{final.name}{TMP_TAG}{os.getpid()}-"


def remove_stale(final: Path) -> None:
    """Remove temporary folders and ``.part`` files that a killed run on `final` left beside it.

    Only those of processes that no longer exist: a run writing the same output at this moment
    keeps its temporaries (their names carry the writer's pid).
    """
    parent = final.parent
    if not parent.is_dir():
        return
    head = f".{final.name}{TMP_TAG}"
    for p in parent.iterdir():
        name = p.name
        if not (name.startswith(head) and p.is_dir() and not p.is_symlink()):
            continue
        pid = name[len(head):].split("-", 1)[0]
        if pid.isdigit() and _alive(int(pid)):
            continue
        shutil.rmtree(p, ignore_errors=True)
    remove_stale_parts(final, legacy_age_s=0.0)  # names without a pid predate them: no live writer


def _sha256(path: Path) -> str | None:
    from toolkit.io.tables import file_sha256

    if path.is_dir():
        import hashlib

        h = hashlib.sha256()
        for f in sorted(q for q in path.rglob("*") if q.is_file()):
            h.update(str(f.relative_to(path)).encode() + b"\0" + file_sha256(f).encode())
        return h.hexdigest()
    if not path.is_file():
        return None
    return file_sha256(path)


#: Nice value of the input-hashing thread (Linux): it runs on the cores the stage leaves idle.
HASHER_NICE = 19


def _yield_to_the_computation() -> None:
    """Lower the calling thread's scheduling priority (Linux, where a thread has a nice value of
    its own): the inputs' SHA-256 then use the cores the stage's computation leaves idle instead
    of taking one from it (measured on `evaluate c2c` of 1 M x 5 M points, 2 cores: the hashing
    of the two 144 MB inputs added 0.1-0.6 s to a 2.1 s command at normal priority). Elsewhere
    setpriority would renice the whole process, so it is left alone."""
    if not sys.platform.startswith("linux"):
        return
    with contextlib.suppress(OSError, AttributeError):
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), HASHER_NICE)


class _Hasher(threading.Thread):
    def __init__(self, inputs: dict[str, Path], skip: tuple[str, ...] = ()) -> None:
        super().__init__(name="stage-input-hashes", daemon=True)
        self.inputs, self.digests, self.error, self.skip = inputs, {}, None, skip
        self.start()

    def run(self) -> None:
        _yield_to_the_computation()
        try:
            for label, p in self.inputs.items():
                if label not in self.skip:
                    self.digests[label] = _sha256(p)
        except OSError as exc:  # a vanished input: recorded as unknown, the stage reports its own error
            self.error = exc

    def result(self, given: dict[str, str] | None = None) -> dict[str, dict]:
        """{label: {path, sha256, bytes}}; `given` digests (computed by the stage itself) fill the skipped."""
        self.join()
        self.digests.update({k: v for k, v in (given or {}).items() if k in self.inputs})
        for label in self.skip:  # the stage did not report it after all: hash it now
            if label in self.inputs and self.digests.get(label) is None:
                self.digests[label] = _sha256(self.inputs[label])
        out = {}
        for label, p in self.inputs.items():
            entry: dict = {"path": str(p.absolute()), "sha256": self.digests.get(label)}
            with contextlib.suppress(OSError):
                if p.is_file():
                    entry["bytes"] = p.stat().st_size
            out[label] = entry
        return out


def check_output_target(config: StageConfig, inputs: dict[str, Path] | None = None) -> Path:
    """The output as a path, checked against its kind and the inputs (`config.input_files()`
    unless given) before anything runs."""
    final = Path(config.output)  # type: ignore[arg-type]
    kind = config.output_kind()
    inputs = config.input_files() if inputs is None else inputs
    refuse_inputs([final], inputs)
    if kind == "file" and final.is_dir():
        raise InputError(f"{final}: is a folder; -o/--output must name a file here")
    if kind == "folder" and final.exists() and not final.is_dir():
        raise InputError(f"{final}: exists and is not a folder; -o/--output must name a folder here")
    for label, p in config.extra_outputs().items():
        refuse_inputs([Path(p)], inputs, what=label)
        if Path(p).is_dir():
            raise InputError(f"{p}: is a folder; the {label} output must name a file")
    if kind == "file":
        refuse_inputs([stage_json_path(final, kind)], inputs)
    return final


def execute(config: StageConfig, compute: Callable[[Path | None], R]) -> R:
    """Run `compute(tmp_output)` under the guards above; returns its result (see module docstring).

    `compute` gets the temporary output path (a file path inside the temporary folder, or the
    temporary folder itself, as ``OUTPUT_KIND`` says; None when nothing is written) and returns
    the result; a result that `compute` did not write itself (``saved`` unset) is saved here.
    """
    t0 = time.perf_counter()
    started = _dt.datetime.now(_dt.timezone.utc)
    if config.output is None:
        result = compute(None)
        _check_empty(config, result)
        return result
    inputs = config.input_files()  # once: for the map and calibrate stages it reads their YAML
    final = check_output_target(config, inputs)
    remove_stale(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmpdir: Path | None = None
    try:
        # Ctrl-C held off until the folder exists and the `finally` below owns it: an interrupt
        # landing between mkdtemp and the `try` left it behind (CI, 2026-12-17, a loaded machine)
        with interrupts_deferred():
            tmpdir = Path(tempfile.mkdtemp(prefix=_tmp_prefix(final), dir=final.parent))
            os.chmod(tmpdir, 0o777 & ~_umask())  # mkdtemp's 0700 would stay on a renamed output folder
        hasher = _Hasher(inputs, config.self_hashed())
        tmp_out = tmpdir / final.name if config.output_kind() == "file" else tmpdir
        result = compute(tmp_out)
        _check_empty(config, result)
        files = getattr(result, "saved", None)
        if files is None:
            files = result.save(tmp_out)
        extras = _commit_extras(tmpdir, config, inputs)
        record = {
            "stage": " ".join(config.COMMAND),
            "command": config.command(final),
            "config": resolved_config(config),
            "inputs": hasher.result(result.input_sha256),
            "outputs": sorted(str(p.relative_to(tmpdir)) for p in tmpdir.rglob("*") if p.is_file()),
            "extra_outputs": extras,
            "statistics": result.statistics,
            "warnings": list(result.warnings),
            "versions": versions(),
            "started_utc": started.isoformat(timespec="seconds"),
            "wall_time_s": round(time.perf_counter() - t0, 3),
        }
        record_path = stage_json_path(tmp_out, config.output_kind())
        write_json_atomic(record_path, record)
        with interrupts_deferred():  # the files of one output move in together, or Ctrl-C waits
            _commit(tmpdir, final, config.output_kind(), inputs, record_path.name)
        result.record = record
        log.info("%s -> %s in %.1f s", record["stage"], final, record["wall_time_s"])
        return result
    finally:
        if tmpdir is not None:
            shutil.rmtree(tmpdir, ignore_errors=True)


def _inside(p: Path, folder: Path) -> bool:
    a, b = Path(os.path.abspath(p)), Path(os.path.abspath(folder))
    return a != b and b in a.parents


def extra_tmp(out: Path, config: StageConfig, label: str) -> Path:
    """Where `compute` writes the extra output `label` (``config.extra_outputs()``) while it runs.

    An extra output inside a folder output goes to its place in the temporary folder; one
    elsewhere to ``.extra/<label>/`` there, moved to its final path when the stage commits.
    """
    final_extra = Path(config.extra_outputs()[label])
    tmpdir = out if config.output_kind() == "folder" else out.parent
    final = Path(config.output)  # type: ignore[arg-type]
    if config.output_kind() == "folder" and _inside(final_extra, final):
        p = tmpdir / Path(os.path.abspath(final_extra)).relative_to(os.path.abspath(final))
    else:
        p = tmpdir / EXTRA_DIR / label / final_extra.name
    p.parent.mkdir(parents=True, exist_ok=True)
    return p


def _commit_extras(tmpdir: Path, config: StageConfig, inputs: dict[str, Path]) -> dict[str, str]:
    """Move the extra outputs written outside the output to their final paths (inputs refused)."""
    out = {}
    for label, final_extra in config.extra_outputs().items():
        final_extra = Path(final_extra)
        out[label] = str(final_extra.absolute())
        staged = tmpdir / EXTRA_DIR / label / final_extra.name
        if not staged.is_file():
            continue
        refuse_inputs([final_extra], inputs, what=label)
        final_extra.parent.mkdir(parents=True, exist_ok=True)
        try:
            os.replace(staged, final_extra)
        except OSError:  # another file system: copy beside it, then rename
            from toolkit.io.atomic import atomic_path

            with atomic_path(final_extra) as tmp:
                shutil.copyfile(staged, tmp)
    shutil.rmtree(tmpdir / EXTRA_DIR, ignore_errors=True)
    return out


def resolved_config(config: StageConfig) -> dict:
    """The config as JSON with every input and output path absolute."""
    data = config.model_dump(mode="json")
    for name in (*config.INPUTS, "output"):
        v = data.get(name)
        if isinstance(v, str):
            data[name] = str(Path(v).absolute())
        elif isinstance(v, list):
            data[name] = [str(Path(x).absolute()) if isinstance(x, str) else x for x in v]
    return data


def _check_empty(config: StageConfig, result: StageResult) -> None:
    if not config.allow_empty and result.is_empty():
        raise InputError(f"{result.empty_reason()}; pass --allow-empty (allow_empty) to accept it")
    if result.is_empty():
        result.warnings.append(f"empty result accepted (allow_empty): {result.empty_reason()}")


def _commit(tmpdir: Path, final: Path, kind: str, inputs: dict[str, Path], record_name: str) -> None:
    """Move the files of `tmpdir` to their final places, the record last (see module docstring)."""
    dest_dir = final.parent if kind == "file" else final
    files = sorted((p for p in tmpdir.rglob("*") if p.is_file()), key=lambda p: p.name == record_name)
    dests = [dest_dir / p.relative_to(tmpdir) for p in files]
    refuse_inputs([d for d in dests if d.exists()], inputs)
    if kind == "folder" and (not final.exists() or (final.is_dir() and not any(final.iterdir()))):
        if final.exists():
            final.rmdir()
        os.rename(tmpdir, final)  # a new folder appears whole
        tmpdir.mkdir()  # for the caller's cleanup
        return
    old_record = dest_dir / record_name
    if old_record.is_file():  # the earlier output is now incomplete: drop its files first
        with contextlib.suppress(InputError, OSError, KeyError):
            earlier = read_stage_json(final, kind)
            for rel in earlier.get("outputs", []):
                p = dest_dir / rel
                if p.is_file() and p not in dests and not any(_same_file(p, i) for i in inputs.values()):
                    p.unlink()
        old_record.unlink()
    for src, dst in zip(files, dests, strict=True):
        dst.parent.mkdir(parents=True, exist_ok=True)
        os.replace(src, dst)


__all__ = ["execute", "extra_tmp", "refuse_inputs", "remove_stale", "versions", "check_output_target", "STAGE_JSON"]
