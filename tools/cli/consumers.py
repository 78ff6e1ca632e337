"""Commands on splits and recordings for people: ``bench`` and ``view``."""

from pathlib import Path
from typing import Annotated, Any

import typer

from lbds.schemas.outputs import create_folder, refuse_inputs
from lbds.tools.cli.app import _progress, app, console
from lbds.tools.cli.options import (
    _count,
    _port,
)


@app.command("bench")
def bench_command(
    splits: Annotated[list[Path], typer.Argument(help="Split files (.h5).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="The report folder.")],
    methods: Annotated[
        str, typer.Option(help="Comma-separated: none, wiener, rl, krishnan, mid.")
    ] = "none,wiener,rl,krishnan,mid",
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
        int | None, typer.Option(help="Local cluster workers (default: cores).", callback=_count)
    ] = None,
    frames: Annotated[
        int | None, typer.Option(help="At most N frames per sequence.", callback=_count)
    ] = None,
    batch: Annotated[int, typer.Option(help="Frames per work unit.", callback=_count)] = 4,
    thresholds: Annotated[
        str, typer.Option(help="'fixed' (shared by every method and frame) or 'sweep' (per frame).")
    ] = "fixed",
) -> None:
    """Deblur every split with every method, score every detector: FD-AROC tables and a report."""
    from lbds.tools.benchmark import parse_param, run_bench

    for split_path in splits:
        refuse_inputs(out, [split_path])
    create_folder(out)
    overrides: dict[str, dict[str, Any]] = {}
    for text in param or []:
        method, key, value = parse_param(text)
        overrides.setdefault(method, {})[key] = value
    with _progress() as bar:
        task = bar.add_task("bench", total=None)
        run = run_bench(
            splits,
            methods=methods.split(","),
            detectors=detectors.split(","),
            out=out,
            params=overrides,
            scheduler=scheduler,
            workers=workers,
            frames=frames,
            batch=batch,
            thresholds=thresholds,
            progress=lambda done, total: bar.update(task, completed=done, total=total),
        )
    console.print(
        f"{run.units} work units ({run.computed} computed, {run.units - run.computed} cached) "
        f"in {run.seconds:.1f} s; report: {out / 'index.html'}"
    )


@app.command("view")
def view_command(
    file: Annotated[Path, typer.Argument(help="A recording (.mcap) or a split (.h5).")],
    port: Annotated[
        int, typer.Option(help="Port on 127.0.0.1; 0 picks a free one.", callback=_port)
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
        refuse_inputs(sync, [file], option="--sync")
    serve(file, port=port, open_browser=not no_browser, sync_path=sync, announce=console.print)
