"""Ctrl-C during a command that lands inside a finaliser (issue 18's 'no traceback, exit 130')."""

from __future__ import annotations

import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent("""
    import os, signal, time
    from cli.main import _interrupt_in_a_command  # noqa: F401
    signal.signal(signal.SIGINT, {handler})

    class Freed:
        def __del__(self):  # as llvmlite's ObjectRef.__del__ when numba frees a module
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)

    try:
        Freed()
        time.sleep(1.0)
        print("went on")
    except KeyboardInterrupt:
        print("interrupted")
""")


def _run(handler: str) -> subprocess.CompletedProcess:
    code = SCRIPT.format(handler=handler)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)


def test_an_interrupt_inside_a_finaliser_is_delivered_after_it():
    p = _run("_interrupt_in_a_command")
    assert p.stdout.strip() == "interrupted" and "Traceback" not in p.stderr, (p.stdout, p.stderr)


def test_python_s_own_handler_drops_it_there():
    # the case the handler is for: default_int_handler raises inside __del__, Python prints
    # "Exception ignored ... Traceback" and the program goes on
    p = _run("signal.default_int_handler")
    assert p.stdout.strip() == "went on" and "Exception ignored" in p.stderr


def test_an_interrupt_wrapped_by_set_name_exits_130():
    """CI, 2026-12-17: Ctrl-C while numba built a class during compilation surfaced as
    "RuntimeError: Error calling __set_name__ ..." (the KeyboardInterrupt is its cause), and the
    command said "Internal error" with exit 1."""
    import click
    from click.testing import CliRunner

    from cli.main import _Main

    class Described:
        def __set_name__(self, owner, name):
            raise KeyboardInterrupt

    @click.group(cls=_Main)
    def group():
        pass

    @group.command()
    def build():
        type("Compiled", (), {"attr": Described()})  # Python wraps the interrupt in a RuntimeError

    @group.command()
    def broken():
        raise RuntimeError("not an interrupt")

    res = CliRunner().invoke(group, ["build"])
    assert res.exit_code == 130 and "Interrupted." in res.output and "Internal error" not in res.output
    res = CliRunner().invoke(group, ["broken"])
    assert res.exit_code == 1 and "Internal error: RuntimeError: not an interrupt" in res.output
