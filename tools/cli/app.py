"""The ``lbds`` application: the Typer app every command registers with, its consoles, the
global options (``--version``, ``-v``) and the progress bars commands share.
"""

import logging
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from lbds.schemas import lbds_version

app = typer.Typer(
    help="Acquire, synchronise and publish the legged-robot motion-blur benchmark.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
console = Console(emoji=False)  # a file name such as "a:x:b" is not an emoji code
err_console = Console(stderr=True, emoji=False)


def _version(value: bool) -> None:
    if value:
        console.print(f"lbds {lbds_version()}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Show the version.")
    ] = False,
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Log progress details.")] = False,
) -> None:
    logging.basicConfig(
        level=logging.INFO if verbose else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
    )


#: What an interrupted command keeps (``lbds: interrupted; <this>``); None: nothing written.
interrupted_keeps: str | None = None


def keep_on_interrupt(note: str) -> None:
    """Say what the command keeps if Ctrl-C or SIGTERM ends it from now on (the outputs it has
    finished, say), instead of "nothing written"."""
    global interrupted_keeps
    interrupted_keeps = note


def new_progress() -> Progress:
    """Progress bars on stderr, erased when done; none where stderr is not a terminal (a log, a
    pipe), which would keep only a blank line of them before a command's one-line error."""
    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        console=err_console,
        transient=True,
        disable=not err_console.is_terminal,
    )


class ProgressBars:
    """One rich progress bar per step name, for the library's ``progress(step, done, total)``."""

    def __init__(self, progress: Progress) -> None:
        self.progress = progress
        self.tasks: dict[str, Any] = {}

    def __call__(self, step: str, done: int, total: int) -> None:
        if step not in self.tasks:
            self.tasks[step] = self.progress.add_task(step, total=total or None)
        self.progress.update(self.tasks[step], completed=done, total=total or None)
