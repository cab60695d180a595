"""Exceptions the toolkit raises for problems with the user's input.

`InputError` means "the input is wrong", not "the code is wrong": the CLI turns it into one
line on stderr and exit code 2, without a traceback. Its message must name the file and,
where it applies, the byte offset, line or field that is at fault.

`caused_by_interrupt` tells a Ctrl-C that arrives wrapped in another exception from a failure.
"""

from __future__ import annotations


class InputError(ValueError):
    """Malformed, missing or inconsistent user input (file, config field, option value)."""


class PartialInputWarning(UserWarning):
    """Part of an input was unusable and skipped; the message counts what was skipped."""


def caused_by_interrupt(exc: BaseException) -> bool:
    """Whether `exc` is, or was caused by, a KeyboardInterrupt: Python wraps one raised inside
    ``__set_name__`` (numba builds classes while it compiles) in a RuntimeError, and Ctrl-C there
    is still Ctrl-C, not a failure of the input or the code."""
    seen: set[int] = set()
    e: BaseException | None = exc
    while e is not None and id(e) not in seen:
        if isinstance(e, KeyboardInterrupt):
            return True
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return False
