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
