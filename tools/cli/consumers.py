"""Commands on splits and recordings for people: ``bench`` and ``view``."""

import logging
from pathlib import Path
from typing import Annotated, Any

import typer

from lbds.schemas.outputs import create_folder, refuse_inputs
from lbds.tools.cli.app import app, console, new_progress
from lbds.tools.cli.options import (
    at_least_one,
    port_number,
    positive_finite,
)

log = logging.getLogger(__name__)


@app.command("bench")
def bench_command(
    splits: Annotated[list[Path] | None, typer.Argument(help="Split files (.h5).")] = None,
    out: Annotated[Path | None, typer.Option("--out", "-o", help="The report folder.")] = None,
    methods: Annotated[
        str,
        typer.Option(
            help="Comma-separated registered methods (--list-methods shows them); empty: only "
            "the --method ones."
        ),
    ] = "none,wiener,rl,krishnan,mid,sharp",
    method: Annotated[
        list[str] | None,
        typer.Option(
            "--method",
            help="A method of yours: module:function or path/to/file.py:function (repeatable).",
        ),
    ] = None,
    list_methods: Annotated[
        bool, typer.Option("--list-methods", help="List the registered methods and exit.")
    ] = False,
    detectors: Annotated[
        str, typer.Option(help="Comma-separated: harris, fast, shi-tomasi, orb, sift.")
    ] = "harris,fast",
    param: Annotated[
        list[str] | None,
        typer.Option("--param", help="METHOD.KEY=VALUE, e.g. wiener.nsr=0.005 (repeatable)."),
    ] = None,
    scheduler: Annotated[
        str | None,
        typer.Option(help="tcp://host:port of a Dask scheduler, or 'synchronous' (no Dask)."),
    ] = None,
    workers: Annotated[
        int | None,
        typer.Option(help="Local cluster workers (default: cores).", callback=at_least_one),
    ] = None,
    frames: Annotated[
        int | None, typer.Option(help="At most N frames per sequence.", callback=at_least_one)
    ] = None,
    batch: Annotated[int, typer.Option(help="Frames per work unit.", callback=at_least_one)] = 4,
    threads: Annotated[
        int | None,
        typer.Option(
            help="OpenCV and FFT threads per worker (default 1; synchronous: LBDS_THREADS or "
            "all cores).",
            callback=at_least_one,
        ),
    ] = None,
    thresholds: Annotated[
        str, typer.Option(help="'fixed' (shared by every method and frame) or 'sweep' (per frame).")
    ] = "fixed",
    protocol: Annotated[
        str,
        typer.Option(
            help="How true positives are counted: 'lbds' (one-to-one within the blur circle, "
            "capped) or 'thesis' (every detection in the full circle, as §3.4.1)."
        ),
    ] = "lbds",
    method_timeout: Annotated[
        float | None,
        typer.Option(
            "--method-timeout",
            metavar="S",
            help="Seconds a method of yours may take per frame before it is stopped (default 600).",
            callback=positive_finite("seconds"),
        ),
    ] = None,
) -> None:
    """Deblur every split with every method, score every detector: FD-AROC tables and a report."""
    from lbds.schemas.errors import ConfigError, LbdsError
    from lbds.tools.benchmark import parse_param, run_bench
    from lbds.tools.benchmark.isolation import DEFAULT_TIMEOUT_S

    if list_methods:
        _print_methods(method or [])
        return
    if not splits or out is None:
        raise ConfigError("lbds bench needs split files and --out REPORT (or --list-methods)")
    for split_path in splits:
        refuse_inputs(out, [split_path])
    create_folder(out, label="--out")
    overrides: dict[str, dict[str, Any]] = {}
    for text in param or []:
        name, key, value = parse_param(text)
        overrides.setdefault(name, {})[key] = value
    with new_progress() as bar:
        task = bar.add_task("bench", total=None)
        try:
            run = run_bench(
                splits,
                methods=methods.split(","),
                method_specs=method or [],
                detectors=detectors.split(","),
                out=out,
                params=overrides,
                scheduler=scheduler,
                workers=workers,
                frames=frames,
                batch=batch,
                thresholds=thresholds,
                protocol=protocol,
                threads=threads,
                method_timeout_s=DEFAULT_TIMEOUT_S if method_timeout is None else method_timeout,
                progress=lambda done, total: bar.update(task, completed=done, total=total),
            )
        except LbdsError as err:  # a method's traceback: with -v, before its one line
            for note in getattr(err, "__notes__", ()):
                log.info("%s", note.rstrip())
            raise
    rejected = f", {run.rejected} of which replace damaged cache entries" if run.rejected else ""
    console.print(
        f"{run.units} work units ({run.computed} computed{rejected}, "
        f"{run.units - run.computed} cached) in {run.seconds:.1f} s; report: {out / 'index.html'}"
    )


def _print_methods(specs: list[str]) -> None:
    """The registered methods (and those ``--method`` names), one line each: name, track,
    version, where from, default parameters (plain text, for reading and for scripts)."""
    from lbds.tools.benchmark.registry import available_methods, load_method

    found = [*available_methods().values(), *(load_method(spec) for spec in specs)]
    width = max(len(m.name) for m in found)
    for m in found:
        defaults = ", ".join(f"{k}={v!r}" for k, v in m.defaults.items()) or "no parameters"
        typer.echo(f"{m.name:<{width}}  {m.track:<10}  v{m.version:<5}  {m.origin}  ({defaults})")


@app.command("view")
def view_command(
    file: Annotated[
        Path,
        typer.Argument(help="A recording (.mcap, or a RUN.parts.json) or a split (.h5)."),
    ],
    port: Annotated[
        int, typer.Option(help="Port on 127.0.0.1; 0 picks a free one.", callback=port_number)
    ] = 0,
    no_browser: Annotated[
        bool, typer.Option("--no-browser", help="Only print the address.")
    ] = False,
    sync: Annotated[
        Path | None, typer.Option(help="The recording's sync result (default: RUN.sync.json).")
    ] = None,
) -> None:
    """Open the data-analysis page (Fig. 4.14) of a recording or split in the browser."""
    from lbds.tools.viewer import serve

    if sync is not None:
        refuse_inputs(sync, [file], label="--sync")
    serve(file, port=port, open_browser=not no_browser, sync_path=sync, announce=console.print)
