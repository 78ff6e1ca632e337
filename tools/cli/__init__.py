"""The ``lbds`` command line.

Every command is a thin edge over the library: it parses options, shows progress, and turns an
:class:`~lbds.schemas.errors.LbdsError` into one line on stderr and exit status 1. The commands
live by what they work on: :mod:`.recording`, :mod:`.dataset`, :mod:`.consumers`, :mod:`.demo`;
:mod:`.app` holds the Typer app and :mod:`.options` the checks of options.
"""

import importlib
import sys

import typer

from lbds.schemas.errors import LbdsError
from lbds.schemas.outputs import os_error
from lbds.tools.cli.app import app, err_console

for _module in (
    "recording",
    "dataset",
    "importing",
    "calibrate",
    "calibrate_imu",
    "consumers",
    "devices",
    "demo",
):  # registers them, in --help's order
    importlib.import_module(f"lbds.tools.cli.{_module}")

__all__ = ["app", "main"]


def _fail(message: str) -> None:
    """One line on stderr, exit status 1."""
    line = " ".join(str(message).split())
    err_console.print(f"lbds: error: {line}", highlight=False, soft_wrap=True, markup=False)
    sys.exit(1)


def main() -> None:
    """Entry point of the ``lbds`` script: every error is one line on stderr and exit status 1."""
    try:
        app(standalone_mode=False)
    except LbdsError as err:
        _fail(str(err))
    except typer.exceptions.TyperException as err:  # a bad option or argument (click's errors)
        message = err.format_message() if hasattr(err, "format_message") else str(err)
        if not message:  # "lbds" alone: the help was shown
            sys.exit(getattr(err, "exit_code", 2))
        _fail(f"{message} (see lbds --help)")
    except OSError as err:  # the net under the checks above: still one line, with the path
        _fail(str(os_error(err, err.filename or "the output")))
    except KeyboardInterrupt:
        err_console.print("lbds: interrupted")
        sys.exit(130)
