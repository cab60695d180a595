"""The `mirrorlidar` command: one subcommand per pipeline stage.

Subcommands live in their own modules (`cli/<name>.py`, each exposing `command`); a stage that
is not built yet simply has no module, so it does not appear in the CLI.
"""

from __future__ import annotations

import os
import signal
import sys


def _interrupted_outside_a_command(signum, frame) -> None:  # noqa: ARG001 - signal handler API
    """Ctrl-C while nothing can be half-written (start-up and imports, argument parsing, exit): one
    line and exit 130 at once (a KeyboardInterrupt there would print a traceback, or click's
    "Aborted!" with exit 1). While a command runs, Ctrl-C raises KeyboardInterrupt as usual so the
    command removes its temporary files (`_Main.invoke`)."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os.write(2, b"Interrupted.\n")
    os._exit(130)


def _interrupt_in_a_command(signum, frame) -> None:
    """Ctrl-C while a command runs: KeyboardInterrupt, except inside a finaliser (a ``__del__``, e.g.
    llvmlite freeing a compiled module), where Python would print it as "Exception ignored ...
    Traceback" and drop it, so the command went on and exited 0; there it is sent again a moment
    later, once the finaliser is done (seen in CI: 1 of 5 interrupts at 2.2 s into a sync)."""
    f = frame
    while f is not None:
        if f.f_code.co_name == "__del__":
            import _thread
            import threading

            threading.Timer(0.01, _thread.interrupt_main, (signum,)).start()
            return
        f = f.f_back
    raise KeyboardInterrupt


# First thing when this module is the program (console script or `python -m cli.main`), before the
# heavy imports below; under a test runner that imports it the handlers stay as they are.
_AS_PROGRAM = os.path.basename(sys.argv[0]) in ("mirrorlidar", "main.py") if sys.argv else False
if _AS_PROGRAM:
    signal.signal(signal.SIGINT, _interrupted_outside_a_command)

import gc  # noqa: E402
import importlib  # noqa: E402
import importlib.util  # noqa: E402
import logging  # noqa: E402
import warnings  # noqa: E402

import click  # noqa: E402

from toolkit.errors import InputError, PartialInputWarning, caused_by_interrupt  # noqa: E402

# Order here is the order in `mirrorlidar --help`.
COMMAND_MODULES = ("simulate", "sync", "project", "calibrate", "map", "evaluate", "report", "reproduce")


class _Main(click.Group):
    """Group that turns user-input errors into one line and exit code 2."""

    def invoke(self, ctx: click.Context):  # noqa: D401 - click API
        quiet = signal.getsignal(signal.SIGINT) is _interrupted_outside_a_command
        if quiet:  # the command may clean up after a KeyboardInterrupt
            signal.signal(signal.SIGINT, _interrupt_in_a_command)
        try:
            return super().invoke(ctx)
        except InputError as exc:
            if ctx.obj and ctx.obj.get("debug"):
                raise
            click.echo(f"Error: {exc}", err=True)
            code = 2
        except (click.ClickException, click.Abort, click.exceptions.Exit, SystemExit):
            raise
        except KeyboardInterrupt:
            click.echo("Interrupted.", err=True)
            code = 130
        except Exception as exc:  # internal failure: exit 1, traceback only with --debug
            if caused_by_interrupt(exc):  # Ctrl-C that Python wrapped (toolkit.errors)
                click.echo("Interrupted.", err=True)
                code = 130
            elif ctx.obj and ctx.obj.get("debug"):
                raise
            else:
                click.echo(f"Internal error: {type(exc).__name__}: {exc} (run with --debug for the traceback)",
                           err=True)
                code = 1
        finally:
            if quiet:
                signal.signal(signal.SIGINT, _interrupted_outside_a_command)
        # Exit outside the handler: with the traceback gone, the failed command's frames and the
        # readers they hold (open files, pyarrow's reader threads) close now, not during interpreter
        # shutdown, where an abandoned pyarrow reader aborts the process ("terminate called ...").
        gc.collect()
        sys.exit(code)


@click.group(cls=_Main, context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.option("--debug", is_flag=True, help="Show full tracebacks instead of one-line errors.")
@click.option("-v", "--verbose", count=True, help="More log output (-v info, -vv debug).")
@click.version_option(package_name="mirrorlidar")
@click.pass_context
def app(ctx: click.Context, debug: bool, verbose: int) -> None:
    """Livox Mid-40 + spinning mirror rig: from raw captures to calibrated maps and reports.

    \b
    Typical chain:
      mirrorlidar simulate calibration -o sim/cal        # or use your own rig's logs
      mirrorlidar calibrate sim/cal/calib.yaml -o calib.json
      mirrorlidar project sim/cal/station1.csv --calibration calib.json --station s1 -o s1.ply
      mirrorlidar evaluate planes --reference sim/cal/gt.pcd --cloud s1.ply --features sim/cal/features.yaml --stations-from calib.json --stations s1 -o eval/planes
      (the README's tour goes on: sync, map, c2c, trajectory, dem, report)
    """
    ctx.ensure_object(dict)
    ctx.obj["debug"] = debug
    level = logging.WARNING - 10 * min(verbose, 2)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    if warnings.showwarning is not _one_line_warning:
        _one_line_warning.default = warnings.showwarning  # type: ignore[attr-defined]
        warnings.showwarning = _one_line_warning


def _one_line_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """PartialInputWarning (what part of an input was skipped) as one stderr line; others as usual."""
    if issubclass(category, PartialInputWarning):
        click.echo(f"Warning: {message}", err=True)
    else:
        _one_line_warning.default(message, category, filename, lineno, file, line)  # type: ignore[attr-defined]


def _lazy_commands(self: _Main, ctx: click.Context) -> list[str]:
    return [n for n in COMMAND_MODULES if n in self.commands or importlib.util.find_spec(f"cli.{n}") is not None]


def _lazy_command(self: _Main, ctx: click.Context, name: str) -> click.Command | None:
    """Import a command's module only when that command is asked for: `mirrorlidar evaluate c2c`
    should not pay for sync's compiled kernels or the report's renderers (seconds of start-up)."""
    if name not in self.commands and name in COMMAND_MODULES and importlib.util.find_spec(f"cli.{name}") is not None:
        self.add_command(importlib.import_module(f"cli.{name}").command, name)
    return self.commands.get(name)


_Main.list_commands = _lazy_commands  # type: ignore[method-assign]
_Main.get_command = _lazy_command  # type: ignore[method-assign]


def main() -> None:
    """Console-script entry point (Ctrl-C anywhere: exit 130 without a traceback)."""
    signal.signal(signal.SIGINT, _interrupted_outside_a_command)
    try:
        app(prog_name="mirrorlidar")
        code = 0
    except KeyboardInterrupt:  # raised before the handler above was in place
        _interrupted_outside_a_command(signal.SIGINT, None)
    except SystemExit as exc:  # click ends every run this way (standalone mode)
        code = exc.code
    _exit_now(code)


def _exit_now(code: int | str | None) -> None:
    """Leave without the interpreter's teardown once the command is done.

    Finalisation first puts SIGINT back to the system default and then spends up to a second
    freeing native libraries (Open3D, pyarrow, numba): a Ctrl-C in that window killed the
    process by the signal itself (returncode -2, nothing on stderr) although its outputs were
    complete. The command has written and closed everything by now; only the streams and the
    log handlers need flushing.
    """
    if isinstance(code, str):  # sys.exit("message"): Python prints it and exits 1
        print(code, file=sys.stderr)
        code = 1
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(0 if code is None else int(code))


if __name__ == "__main__":
    main()
