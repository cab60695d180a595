"""Exceptions the toolkit raises for problems with the user's input.

`InputError` means "the input is wrong", not "the code is wrong": the CLI turns it into one
line on stderr and exit code 2, without a traceback. Its message must name the file and,
where it applies, the byte offset, line or field that is at fault.
"""

from __future__ import annotations


class InputError(ValueError):
    """Malformed, missing or inconsistent user input (file, config field, option value)."""


class PartialInputWarning(UserWarning):
    """Part of an input was unusable and skipped; the message counts what was skipped."""
