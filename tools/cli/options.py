"""Checks of command-line options, and the options' names in the library's errors.

Each check is a Typer callback (a bad value becomes click's one-line "Invalid value for …") or,
for outputs, raises :class:`~lbds.schemas.errors.OutputError` before anything is written.

The library names the thing at fault and the problem, never an option; :func:`options_named`
adds them: an error about an argument's value (:attr:`~lbds.schemas.errors.LbdsError.parameter`)
gets the option that gave it in front, one that an option would remedy
(:attr:`~lbds.schemas.errors.LbdsError.remedy`) gets what to give after it.
"""

import contextlib
import math
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path

import typer

from lbds.schemas.errors import LbdsError, OutputError
from lbds.schemas.outputs import refuse_inputs

#: The option of every command that names its output, for the library's ``out`` argument.
OUT = {"out": "--out"}


def in_option_words(err: LbdsError, options: Mapping[str, str], remedies: Mapping[str, str]) -> str:
    """The message of ``err`` with the command's option names.

    Args:
        options: library argument → the option that gave it (``{"duration_s": "--duration"}``),
            for a message about that argument's value: a leading ``duration_s=`` becomes
            ``--duration ``, a leading ``duration_s`` (the argument's name) ``--duration``, and
            before any other message (it begins with the value) the option is put.
        remedies: library argument → its option, as words to put after a message that the
            argument would remedy (it ends with the remedy: ``…; give a calibration file``), with
            their separator: ``{"calibration": " (--calibration FILE)"}``.
    """
    message = str(err)
    name = err.parameter
    if name is not None and name in options:
        option = options[name]
        if message.startswith(f"{name}="):
            message = f"{option} {message.removeprefix(f'{name}=')}"
        elif message.startswith((f"{name} ", f"{name}:")):
            message = option + message.removeprefix(name)
        else:
            message = f"{option} {message}"
    if err.remedy is not None and err.remedy in remedies:
        message += remedies[err.remedy]
    return message


@contextlib.contextmanager
def options_named(
    options: Mapping[str, str] = OUT, remedies: Mapping[str, str] | None = None
) -> Iterator[None]:
    """Re-raise the library's errors of the block with the command's option names.

    The error keeps its type and traceback; its message becomes :func:`in_option_words`'s, and
    its ``parameter`` and ``remedy`` are cleared (they are worded now).
    """
    try:
        yield
    except LbdsError as err:
        err.args = (in_option_words(err, options, remedies or {}),)
        err.parameter = err.remedy = None
        raise


# --- option checks: every numeric option is range-checked, every output path vetted ---------------

SEED_MAX = 2**32 - 1


def seed_in_range(value: int) -> int:
    if not 0 <= value <= SEED_MAX:
        raise typer.BadParameter(f"{value} is outside 0 … {SEED_MAX}")
    return value


def positive_finite(unit: str, *, most: float = math.inf) -> Callable[[float | None], float | None]:
    """A check for a positive, finite option (None passes: the default applies)."""

    def check(value: float | None) -> float | None:
        if value is not None and not (math.isfinite(value) and 0 < value <= most):
            bound = f" up to {most:g}" if math.isfinite(most) else ""
            raise typer.BadParameter(f"{value} is not a positive finite number of {unit}{bound}")
        return value

    return check


def chunk_compression(value: str | None) -> str | None:
    """A check for ``--compression`` (None passes: the rig file's or the default applies)."""
    from lbds.schemas.recording.compression import ChunkCompression

    if value is not None:
        try:
            ChunkCompression.parse(value)
        except LbdsError as err:
            raise typer.BadParameter(str(err)) from err
    return value


def fraction_below_one(value: float | None) -> float | None:
    if value is not None and not (math.isfinite(value) and 0.0 <= value < 1.0):
        raise typer.BadParameter(f"{value} is not a fraction from 0 to below 1")
    return value


def offset_within_1s(value: float) -> float:
    if not (math.isfinite(value) and abs(value) <= 1.0):
        raise typer.BadParameter(f"{value} is not a finite number of seconds within ±1")
    return value


def port_number(value: int) -> int:
    if not 0 <= value <= 65535:
        raise typer.BadParameter(f"{value} is not a port (1 … 65535, or 0 for a free one)")
    return value


def at_least_one(value: int | None) -> int | None:
    if value is not None and value < 1:
        raise typer.BadParameter(f"{value}: give 1 or more")
    return value


def check_output(
    path: Path, *, option: str, suffixes: tuple[str, ...], inputs: tuple[Path | None, ...] = ()
) -> Path:
    """Check an output file's name and that it is none of the inputs (by file identity)."""
    if path.suffix.lower() not in suffixes:
        raise OutputError(f"{option} {path}: give a file name ending in {' or '.join(suffixes)}")
    if path.is_dir():
        raise OutputError(f"{option} {path}: is a folder; give a file name")
    refuse_inputs(path, inputs, label=option)
    return path
