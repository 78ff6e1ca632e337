"""The ``lbds`` command line.

Every command is a thin edge over the library: it parses options, shows progress, and turns an
:class:`~lbds.schemas.errors.LbdsError` into one line on stderr and exit status 1. The commands
live by what they work on: :mod:`.recording`, :mod:`.dataset`, :mod:`.consumers`, :mod:`.demo`;
:mod:`.app` holds the Typer app and :mod:`.options` the checks of options.

Ctrl-C (SIGINT) and SIGTERM end a command with one line, ``lbds: interrupted; nothing written``
(or what the command keeps), and exit status 130 or 143 (128 + the signal's number, as a shell
reports a process the signal ended). The signal is raised in the command as :class:`Interrupted`,
which every output's ``with`` block (:func:`lbds.schemas.outputs.atomic_output`) unwinds through,
removing its temporary file. The handlers are in place from the start, while the commands'
modules are imported, so a signal during start-up is that one line too. A command's worker
processes (which start as the script does) ignore Ctrl-C: the terminal sends it to them too, and
the command stops them.
"""

import importlib
import logging
import multiprocessing
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from types import FrameType
from typing import Any

__all__ = ["Interrupted", "app", "main"]

#: The signals that end a command with one line.
SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(BaseException):
    """A signal ends the command (not an Exception: no ``except Exception`` keeps it going, and
    not a KeyboardInterrupt, which Typer turns into a silent ``Exit(130)``)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def _raise_interrupted(signum: int, _frame: FrameType | None) -> None:
    logging.disable(logging.WARNING)  # the clean-up's warnings (a pool's workers killed, ...)
    raise Interrupted(signum)


@contextmanager
def signals_raise() -> Iterator[None]:
    """SIGINT and SIGTERM raise :class:`Interrupted` inside the block (the main thread's
    handlers; elsewhere, where Python allows no handler, the block runs as it is)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    before: list[Callable[[int, FrameType | None], Any] | int | None] = [
        signal.signal(signum, _raise_interrupted) for signum in SIGNALS
    ]
    try:
        yield
    finally:
        for signum, handler in zip(SIGNALS, before, strict=True):
            signal.signal(signum, handler)


def _interrupted(signum: int) -> None:
    """One line on stderr, exit status 128 + the signal's number."""
    for ignored in SIGNALS:  # a second Ctrl-C while the line is written changes nothing
        if threading.current_thread() is threading.main_thread():
            signal.signal(ignored, signal.SIG_IGN)
    app_module = sys.modules.get("lbds.tools.cli.app")  # not there: interrupted at start-up
    kept = getattr(app_module, "interrupted_keeps", None)
    sys.stderr.write(f"lbds: interrupted; {kept or 'nothing written'}\n")
    sys.stderr.flush()
    sys.exit(128 + signum)


def _register() -> Any:
    """Import the commands' modules (which registers them, in --help's order); the app."""
    for module in (
        "recording",
        "dataset",
        "importing",
        "calibrate",
        "calibrate_imu",
        "consumers",
        "devices",
        "demo",
    ):
        importlib.import_module(f"lbds.tools.cli.{module}")
    return importlib.import_module("lbds.tools.cli.app").app


if multiprocessing.current_process().name != "MainProcess":  # set before a child imports
    # A worker process of a command (export's, simulate's, bench's), started as the lbds script
    # is: Ctrl-C, sent to every process of the terminal, is the command's to handle (it stops
    # its workers); a worker's own line or traceback would be a second one.
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    app = _register()
else:
    with signals_raise():  # the script's start-up (a signal during the imports: one line too)
        try:
            app = _register()
        except Interrupted as _err:
            _interrupted(_err.signum)


def _fail(message: str) -> None:
    """One line on stderr, exit status 1."""
    from lbds.tools.cli.app import err_console

    line = " ".join(str(message).split())
    err_console.print(f"lbds: error: {line}", highlight=False, soft_wrap=True, markup=False)
    sys.exit(1)


def main() -> None:
    """Entry point of the ``lbds`` script: every error is one line on stderr and exit status 1;
    Ctrl-C or SIGTERM one line and 130 or 143 (module docstring)."""
    import typer

    from lbds.schemas.errors import LbdsError
    from lbds.schemas.outputs import os_error

    with signals_raise():
        try:
            code = app(standalone_mode=False)
        except Interrupted as err:
            _interrupted(err.signum)
        except LbdsError as err:
            _fail(str(err))
        except typer.exceptions.TyperException as err:  # a bad option or argument
            message = err.format_message() if hasattr(err, "format_message") else str(err)
            if not message:  # "lbds" alone: the help was shown
                sys.exit(getattr(err, "exit_code", 2))
            _fail(f"{message} (see lbds --help)")
        except OSError as err:  # the net under the checks above: still one line, with the path
            _fail(str(os_error(err, err.filename or "the output")))
    if code == 130:  # Typer's Exit(130) for a KeyboardInterrupt (raised by code of others)
        _interrupted(signal.SIGINT)
    if isinstance(code, int) and code:  # a typer.Exit(code) a command raised
        sys.exit(code)
