"""Atomic file output: write to a temporary file in the same folder, then rename.

A failed or interrupted run therefore never leaves a half-written file under the final name
and never damages an earlier result with the same name.

- ``atomic_path(path)``: one file.
- ``atomic_paths(paths)``: several files that belong together (a point table and its sidecars):
  all are written under temporary names first and renamed only when every one is complete, with
  Ctrl-C held off during the renames, so an interrupted or failed run (a full disk included)
  leaves either all the new files or all the old ones.
- ``interrupts_deferred()``: a block that Ctrl-C does not split (the signal is delivered after it),
  for a sequence of renames that must not stop half-way.
- ``remove_stale_parts(path)``: temporary files of an earlier run on the same output that was
  killed (SIGKILL, power loss) before it could clean up. Temporary names carry the writer's
  process id, so only those of processes that no longer run are removed.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import signal
import tempfile
import threading
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

log = logging.getLogger(__name__)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside `path`; on success rename it onto `path`.

    The temporary name keeps the final extension (libraries such as Open3D and laspy pick the
    format from it). On any exception the temporary file is removed and `path` is untouched.

    The name is reserved with mkstemp and the empty file removed again, so the writer creates
    the file itself: on ext4, a writer that truncates an existing file (as pyarrow and most
    libraries do on open) makes close() wait for the whole file to reach the disk (~0.1 s per
    200 MB, measured), which a newly created file does not.
    """
    final = Path(path)
    tmp = _reserve(final, suffix)
    try:
        yield tmp
        _complete(tmp)
        os.replace(tmp, final)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


def _reserve(final: Path, suffix: str | None) -> Path:
    """A free temporary name beside `final` (its folder created), ending in `suffix` (default: the
    final extension); the writer creates the file itself (see atomic_path)."""
    final.parent.mkdir(parents=True, exist_ok=True)
    ext = suffix if suffix is not None else "".join(final.suffixes[-1:])
    fd, tmp_name = tempfile.mkstemp(prefix=f".{final.stem}.{os.getpid()}-", suffix=f".part{ext}", dir=final.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    tmp.unlink()
    return tmp


def _complete(tmp: Path) -> None:
    """A written temporary file made ready for its rename: an empty file when the writer wrote
    nothing, the usual permissions (0o666 less the umask) whoever created it."""
    if not tmp.exists():
        tmp.touch()
    os.chmod(tmp, 0o666 & ~_umask())


@contextlib.contextmanager
def interrupts_deferred() -> Iterator[None]:
    """Hold Ctrl-C (SIGINT) until the block is done, then deliver it (main thread only: other
    threads never receive it)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    got: list[int] = []
    try:
        old = signal.signal(signal.SIGINT, lambda signum, frame: got.append(signum))
    except ValueError:  # not the main interpreter
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
        if got:
            if callable(old):
                old(signal.SIGINT, None)
            elif old != signal.SIG_IGN:
                raise KeyboardInterrupt


@contextlib.contextmanager
def atomic_paths(paths: Sequence[str | os.PathLike]) -> Iterator[list[Path]]:
    """Yield temporary paths for several files; rename all of them onto `paths` on success.

    Nothing is renamed until the block has finished (so a full disk or an error while writing
    any of them leaves all earlier files as they were), and the renames run with Ctrl-C held
    off, so they are not separated by an interrupt. On any exception every temporary file is
    removed.
    """
    finals = [Path(p) for p in paths]
    tmps = [_reserve(final, None) for final in finals]
    try:
        yield tmps
        for tmp in tmps:
            _complete(tmp)
        with interrupts_deferred():
            for tmp, final in zip(tmps, finals, strict=True):
                os.replace(tmp, final)
    except BaseException:
        for tmp in tmps:
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
        raise


_PID = re.compile(r"\.(\d+)-[^.]*\.part")


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


def remove_stale_parts(path: str | os.PathLike, legacy_age_s: float = 3600.0) -> list[Path]:
    """Remove the temporary files of killed earlier runs writing `path` (or its sidecars named
    ``<stem>.*``); returns what was removed. A temporary name without a process id (written before
    names carried one) is removed when older than `legacy_age_s`."""
    final = Path(path)
    folder = final.parent if str(final.parent) else Path(".")
    if not folder.is_dir():
        return []
    removed = []
    head = f".{final.stem}."
    now = time.time()
    for f in folder.iterdir():
        name = f.name
        if not (name.startswith(head) or name.startswith("." + head)) or ".part" not in name:
            continue
        pids = [int(x) for x in _PID.findall(name)]
        try:
            stale = (not _alive(pids[0])) if pids else (now - f.lstat().st_mtime > legacy_age_s)
            if stale and f.is_file():
                f.unlink()
                removed.append(f)
        except OSError:
            continue
    if removed:
        log.info("removed %d temporary files of an earlier, killed run: %s", len(removed),
                 ", ".join(p.name for p in removed))
    return removed


_UMASK_LOCK = threading.Lock()


def _umask() -> int:
    """The process umask. Reading it means setting it, so it is read under a lock; Linux also
    exposes it in /proc without touching it, which is preferred."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    with _UMASK_LOCK:
        mask = os.umask(0o022)
        os.umask(mask)
    return mask


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    """Write a text file atomically (UTF-8)."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def write_json_atomic(path: str | os.PathLike, obj: object) -> None:
    """Write `obj` as indented JSON atomically."""
    import json

    write_text_atomic(path, json.dumps(obj, indent=2, sort_keys=False, default=_json_default) + "\n")


def _json_default(o: object) -> object:
    import numpy as np

    if isinstance(o, np.bool_):  # a comparison of NumPy numbers, e.g. a bound check
        return bool(o)
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
