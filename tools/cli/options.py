"""Checks of command-line options: every numeric option range-checked, every output vetted.

Each check is a Typer callback (a bad value becomes click's one-line "Invalid value for …") or,
for outputs, raises :class:`~lbds.schemas.errors.OutputError` before anything is written.
"""

import math
from collections.abc import Callable
from pathlib import Path

import typer

from lbds.schemas.errors import OutputError
from lbds.schemas.outputs import refuse_inputs

# --- option checks: every numeric option is range-checked, every output path vetted ---------------

SEED_MAX = 2**32 - 1


def _seed(value: int) -> int:
    if not 0 <= value <= SEED_MAX:
        raise typer.BadParameter(f"{value} is outside 0 … {SEED_MAX}")
    return value


def _positive(unit: str, *, most: float = math.inf) -> Callable[[float | None], float | None]:
    """A check for a positive, finite option (None passes: the default applies)."""

    def check(value: float | None) -> float | None:
        if value is not None and not (math.isfinite(value) and 0 < value <= most):
            bound = f" up to {most:g}" if math.isfinite(most) else ""
            raise typer.BadParameter(f"{value} is not a positive finite number of {unit}{bound}")
        return value

    return check


def _fraction(value: float | None) -> float | None:
    if value is not None and not (math.isfinite(value) and 0.0 <= value < 1.0):
        raise typer.BadParameter(f"{value} is not a fraction from 0 to below 1")
    return value


def _offset_s(value: float) -> float:
    if not (math.isfinite(value) and abs(value) <= 1.0):
        raise typer.BadParameter(f"{value} is not a finite number of seconds within ±1")
    return value


def _port(value: int) -> int:
    if not 0 <= value <= 65535:
        raise typer.BadParameter(f"{value} is not a port (1 … 65535, or 0 for a free one)")
    return value


def _count(value: int | None) -> int | None:
    if value is not None and value < 1:
        raise typer.BadParameter(f"{value}: give 1 or more")
    return value


def _output(
    path: Path, *, option: str, suffixes: tuple[str, ...], inputs: tuple[Path | None, ...] = ()
) -> Path:
    """Check an output file's name and that it is none of the inputs (by file identity)."""
    if path.suffix.lower() not in suffixes:
        raise OutputError(f"{option} {path}: give a file name ending in {' or '.join(suffixes)}")
    if path.is_dir():
        raise OutputError(f"{option} {path}: is a folder; give a file name")
    refuse_inputs(path, inputs, option=option)
    return path
