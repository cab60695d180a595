"""Helpers shared by the CLI commands: progress bars and option parsing."""

from __future__ import annotations

import sys
from collections.abc import Iterable, Iterator
from typing import TypeVar

import click
from tqdm import tqdm

from toolkit.errors import InputError

T = TypeVar("T")


def progress(iterable: Iterable[T], total: int | None = None, desc: str = "", unit: str = "it") -> Iterator[T]:
    """A tqdm progress bar on stderr, silent when stderr is not a terminal."""
    return iter(tqdm(iterable, total=total, desc=desc, unit=unit, disable=not sys.stderr.isatty(),
                     dynamic_ncols=True, leave=False))


def parse_floats(text: str, n: int, what: str) -> list[float]:
    """Parse 'a,b,c' into exactly `n` floats, or raise a one-line InputError."""
    parts = [p for p in text.replace(" ", "").split(",") if p]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise InputError(f"{what}: expected {n} comma-separated numbers, got {text!r}") from None
    if len(values) != n:
        raise InputError(f"{what}: expected {n} comma-separated numbers, got {len(values)}")
    return values


def echo_table(rows: list[tuple[str, object]], title: str | None = None) -> None:
    """Print a two-column key/value table to stdout."""
    if title:
        click.echo(title)
    width = max((len(k) for k, _ in rows), default=0)
    for key, value in rows:
        if isinstance(value, float):
            value = f"{value:.6g}"
        click.echo(f"  {key:<{width}}  {value}")


def reuse_freed_memory() -> bool:
    """Ask glibc to keep freed large blocks for reuse instead of returning them to the kernel.

    Streaming stages allocate and free tens of MB of NumPy arrays per million points; by default
    glibc unmaps each freed block, so the next one page-faults its memory in again (~7 % of
    `sync`'s CPU time, measured). Raising the mmap and trim thresholds keeps them in the heap,
    at the cost of RSS staying at its peak. A no-op (False) where glibc is not the allocator.
    """
    import ctypes
    import ctypes.util

    name = ctypes.util.find_library("c")
    if not sys.platform.startswith("linux") or not name:
        return False
    try:
        libc = ctypes.CDLL(name)
        m_trim_threshold, m_mmap_threshold = -1, -3
        ok = libc.mallopt(m_mmap_threshold, 32 << 20)  # glibc's largest allowed value on 64-bit
        return bool(ok and libc.mallopt(m_trim_threshold, 1 << 30))
    except (OSError, AttributeError):
        return False
