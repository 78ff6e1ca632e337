"""The ``lbds`` command line.

Every command is a thin edge over the library: it parses options, shows progress, and turns an
:class:`~lbds.schemas.errors.LbdsError` into one line on stderr and exit status 1.
"""

import json
import logging
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

from lbds.acquire.virtual_rig.scenarios import SCENARIOS, SCENES, scenario
from lbds.schemas import lbds_version
from lbds.schemas.errors import ConfigError, LbdsError, OutputError
from lbds.schemas.outputs import create_folder, os_error, refuse_inputs, write_text
from lbds.schemas.recording.reader import Recording, describe

app = typer.Typer(
    help="Acquire, synchronise and publish the legged-robot motion-blur benchmark.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
console = Console()
err_console = Console(stderr=True)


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


def _progress() -> Progress:
    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        console=err_console,
        transient=True,
    )


def run_simulation(
    name: str,
    out: Path,
    *,
    seed: int,
    duration: float | None = None,
    scene: str | None = None,
    camera_mode: str | None = None,
    true_fps: float | None = None,
    mocap_loss: float | None = None,
) -> Any:
    chosen = scenario(
        name,
        scene=scene,
        duration_s=duration,
        camera_mode=camera_mode,
        true_fps=true_fps,
        mocap_loss=mocap_loss,
    )
    with _progress() as progress:
        task = progress.add_task(f"simulating {name}", total=None)

        def report(_stage: str, done: int, total: int) -> None:
            progress.update(task, completed=done, total=total)

        from lbds.acquire.virtual_rig.simulate import simulate

        return simulate(chosen, out=out, seed=seed, progress=report)


@app.command("simulate")
def simulate_command(
    scenario_name: Annotated[
        str, typer.Argument(metavar="SCENARIO", help=f"One of: {', '.join(SCENARIOS)}.")
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="The recording to write (.mcap).")],
    seed: Annotated[
        int,
        typer.Option(help="Random seed (0 … 2³²−1); same seed, same recording.", callback=_seed),
    ] = 0,
    duration: Annotated[
        float | None,
        typer.Option(
            help="Seconds of robot walk (sensorhex only; default Table 4.3).",
            callback=_positive("seconds"),
        ),
    ] = None,
    scene: Annotated[str | None, typer.Option(help=f"One of: {', '.join(SCENES)}.")] = None,
    camera_mode: Annotated[str | None, typer.Option(help="1280x960 (default) or 1024x768.")] = None,
    true_fps: Annotated[
        float | None,
        typer.Option(
            help="True camera frame rate (sensorhex; default 14.98 of nominal 15; thesis: 14).",
            callback=_positive("frames per second", most=200),
        ),
    ] = None,
    mocap_loss: Annotated[
        float | None,
        typer.Option(
            help="Fraction of mocap frames lost (sensorhex; default 0.1).", callback=_fraction
        ),
    ] = None,
) -> None:
    """Record a run of the virtual rig: OUT.mcap, plus OUT.truth.json/.npz (ground truth)."""
    _output(out, option="--out", suffixes=(".mcap",))
    start = time.perf_counter()
    result = run_simulation(
        scenario_name,
        out,
        seed=seed,
        duration=duration,
        scene=scene,
        camera_mode=camera_mode,
        true_fps=true_fps,
        mocap_loss=mocap_loss,
    )
    elapsed = time.perf_counter() - start
    console.print(
        f"{result.recording}: {result.frames} frames, {sum(result.message_counts.values())} "
        f"messages, {result.duration_s:.1f} s simulated in {elapsed:.1f} s; truth: {result.truth}"
    )


def _info_table(info: dict[str, Any]) -> None:
    console.print(
        f"[bold]{info['file']}[/bold]  {info['size_bytes'] / 1e6:.1f} MB, "
        f"{info['duration_s']:.2f} s, {info['messages']} messages in {info['chunks']} chunks"
    )
    table = Table("topic", "type", "messages", "rate [Hz]")
    for t in info["topics"]:
        table.add_row(t["topic"], t["type"], str(t["messages"]), f"{t['rate_hz']:.2f}")
    console.print(table)
    for name, record in info["metadata"].items():
        console.print(f"[bold]{name}[/bold]")
        for key, value in record.items():
            text = json.dumps(value)
            console.print(f"  {key}: {text if len(text) < 300 else text[:297] + '...'}")


def _describe_split(path: Path) -> dict[str, Any]:
    from lbds.dataset.split import open_split

    with open_split(path) as split:
        sequences = []
        for name, sequence in split.sequences.items():
            frames = sequence.dataset("frames/blurred")
            kernels = sequence.dataset("psf/kernels")
            sequences.append(
                {
                    "sequence": name,
                    "frames": len(sequence),
                    "frame_shape": list(frames.shape[1:]),
                    "sharp": sequence.has_sharp,
                    "psf_grid": list(kernels.shape[1:]),
                    "motion": sequence.streams,
                    "attrs": sequence.attrs,
                }
            )
        return {
            "file": str(path),
            "size_bytes": path.stat().st_size,
            "attrs": split.attrs,
            "sequences": sequences,
        }


@app.command("info")
def info_command(
    file: Annotated[Path, typer.Argument(help="A recording (.mcap) or a split (.h5).")],
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON instead of tables.")] = False,
) -> None:
    """Summarise a recording (topics, counts, rates, metadata) or a split (its sequences)."""
    if file.is_dir():
        raise ConfigError(f"{file}: is a folder; give a recording (.mcap) or a split (.h5)")
    if file.suffix in (".h5", ".hdf5"):
        split_info = _describe_split(file)
        if as_json:
            sys.stdout.write(json.dumps(split_info, indent=1, default=str) + "\n")
            return
        console.print(f"[bold]{file}[/bold]  {split_info['size_bytes'] / 1e6:.1f} MB")
        console.print(json.dumps(split_info["attrs"], default=str))
        table = Table("sequence", "frames", "frame shape", "sharp", "PSF grid", "motion")
        for q in split_info["sequences"]:
            table.add_row(
                q["sequence"],
                str(q["frames"]),
                "×".join(map(str, q["frame_shape"])),
                "yes" if q["sharp"] else "no",
                "×".join(map(str, q["psf_grid"])),
                ", ".join(q["motion"]),
            )
        console.print(table)
        return
    with Recording(file) as recording:
        info = describe(recording)
        if as_json:
            sys.stdout.write(json.dumps(info, indent=1) + "\n")
        else:
            _info_table(info)
        recording.metadata()  # shown as stored above; now say what is wrong with it, if anything


@app.command("demo")
def demo_command(
    out: Annotated[Path, typer.Option("--out", "-o", help="Folder for every output.")] = Path(
        "demo-out"
    ),
    seed: Annotated[int, typer.Option(help="Random seed (0 … 2³²−1).", callback=_seed)] = 0,
    view: Annotated[
        bool, typer.Option("--view", help="Then open the viewer on the demo's recording.")
    ] = False,
) -> None:
    """Run the whole chain on the virtual rig (emulate → record → sync → export → bench)."""
    import threading

    from lbds.acquire.emulate import start_emulation
    from lbds.acquire.recorder import Recorder
    from lbds.acquire.rig import save_rig
    from lbds.tools.plots import contact_sheet, motion_plot

    create_folder(out)
    recording_path = out / "sensorhex-22.mcap"
    sync_path = out / "sensorhex-22.sync.json"
    split_path = out / "SensoRHex.h5"
    console.print("1/7 lbds emulate: 8 s of SensoRHex at 22 cm/s on ptys, NatNet and TCP")
    emulation = start_emulation(
        scenario("sensorhex-22", duration_s=8.0), seed=seed, natnet_ports=(0, 0)
    )
    try:
        save_rig(emulation.rig, out / "rig.yaml")
        console.print(f"2/7 lbds record --rig {out / 'rig.yaml'} --out {recording_path}")
        recorder = Recorder(  # a rerun of the demo replaces its recording
            emulation.rig, recording_path, duration_s=30.0, overwrite=True
        )

        def stop_after_the_run() -> None:
            while not emulation.finished:
                time.sleep(0.2)
            time.sleep(0.5)
            recorder.stop()

        threading.Thread(target=stop_after_the_run, daemon=True).start()
        _record_with_live_view(recorder, recording_path)
    finally:
        emulation.stop()
    console.print(f"   emulators sent: {json.dumps(emulation.counts())}")
    console.print("3/7 lbds info")
    with Recording(recording_path) as recording:
        info = describe(recording)
        write_text(out / "info.json", json.dumps(info, indent=1))
        _info_table(info)
        console.print("4/7 contact sheet and motion plot")
        sheet = contact_sheet(recording, out / "contact_sheet.png")
        plot = motion_plot(recording, out / "motion.png")
    console.print(f"5/7 lbds sync {recording_path} --out {sync_path} --plot {out / 'sync.png'}")
    sync_command(recording_path, sync_path, plot=out / "sync.png")
    console.print(f"6/7 lbds export {recording_path} --split SensoRHex --out {split_path}")
    export_command([recording_path], split="SensoRHex", out=split_path)
    validate_command(split_path)
    report = out / "report"
    console.print(
        f"7/7 lbds bench {split_path} --methods none,wiener,mid --detectors harris,fast "
        f"--frames 6 --out {report}"
    )
    bench_command(
        [split_path], report, methods="none,wiener,mid", detectors="harris,fast", frames=6
    )
    console.print(
        f"demo outputs in {out}/: rig.yaml, {recording_path.name}, info.json, {sheet.name}, "
        f"{plot.name}, {sync_path.name}, sync.png; the split: {split_path}; "
        f"the bench report: {report / 'index.html'}"
    )
    if view:
        from lbds.tools.viewer import serve

        serve(recording_path, port=0, open_browser=True, announce=console.print)


def _status_table(statuses: list[Any], bytes_written: int, elapsed_s: float) -> Table:
    table = Table(
        "device",
        "backend",
        "state",
        "Hz",
        "samples",
        "lost",
        "bad sum",
        "incompl.",
        "dropped",
        title=f"lbds record: {elapsed_s:.0f} s, {bytes_written / 1e6:.1f} MB written",
    )
    for s in statuses:
        table.add_row(
            s.name,
            s.backend,
            s.state,
            f"{s.rate_hz:.1f}",
            str(s.samples),
            str(s.device_lost),
            str(s.bad_checksums),
            str(s.incomplete_frames),
            f"[red]{s.recorder_dropped}[/red]" if s.recorder_dropped else "0",
        )
    return table


@app.command("record")
def record_command(
    rig: Annotated[Path, typer.Option("--rig", help="The rig file (YAML).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="The recording to write (.mcap).")],
    duration: Annotated[
        float | None,
        typer.Option(
            help="Stop after this many seconds (default: Ctrl-C).", callback=_positive("seconds")
        ),
    ] = None,
    overwrite: Annotated[
        bool,
        typer.Option(
            "--overwrite", help="Replace an existing --out, once the new recording has data."
        ),
    ] = False,
) -> None:
    """Record every device of a rig into one MCAP file; Ctrl-C or SIGTERM finalise it."""
    import signal

    from lbds.acquire.recorder import Recorder
    from lbds.acquire.rig import load_rig

    _output(out, option="--out", suffixes=(".mcap",), inputs=(rig,))
    _wait_for(rig, seconds=RIG_WAIT_S)
    recorder = Recorder(load_rig(rig), out, duration_s=duration, overwrite=overwrite)
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: recorder.stop())
    _record_with_live_view(recorder, out)


RIG_WAIT_S = 15.0


def _wait_for(path: Path, *, seconds: float) -> None:
    """Give a rig file that ``lbds emulate`` is about to write a few seconds to appear."""
    if path.exists():
        return
    err_console.print(f"lbds record: waiting up to {seconds:.0f} s for {path} to appear")
    deadline = time.monotonic() + seconds
    while not path.exists() and time.monotonic() < deadline:
        time.sleep(0.1)


def _record_with_live_view(recorder: Any, out: Path) -> None:
    """Run a recorder with the live table of rates and losses; fail if it dropped anything."""
    from rich.live import Live

    start = time.monotonic()
    with Live(console=err_console, refresh_per_second=2, transient=False) as live:

        def show(statuses: list[Any], bytes_written: int) -> None:
            live.update(_status_table(statuses, bytes_written, time.monotonic() - start))

        try:
            final = recorder.run(on_status=show)
        except LbdsError:
            live.stop()
            err_console.line()  # the error's one line after the table, not on its last row
            raise
        show(final, recorder.bytes_written)  # rates over the whole recording
    dropped = sum(s.recorder_dropped for s in final)
    console.print(
        f"{out}: {sum(s.samples for s in final)} samples from {len(final)} devices, "
        f"recorder-side losses: {dropped}"
    )
    if dropped:
        raise LbdsError(f"{out}: the recorder dropped {dropped} samples (see /diagnostics)")


@app.command("emulate")
def emulate_command(
    scenario_name: Annotated[
        str, typer.Argument(metavar="SCENARIO", help="A sensorhex-* scenario.")
    ],
    rig_out: Annotated[Path, typer.Option("--rig-out", help="The rig file to write (YAML).")],
    seed: Annotated[
        int, typer.Option(help="Random seed of the virtual run (0 … 2³²−1).", callback=_seed)
    ] = 0,
    duration: Annotated[
        float | None,
        typer.Option(help="Seconds of walk to serve.", callback=_positive("seconds")),
    ] = None,
    mocap_loss: Annotated[
        float | None,
        typer.Option(help="Fraction of NatNet frames the server drops.", callback=_fraction),
    ] = None,
    natnet_port: Annotated[
        int,
        typer.Option(help="Motive's command port (data: +1; 0: free ports).", callback=_port),
    ] = 1510,
    true_fps: Annotated[
        float | None,
        typer.Option(
            help="The camera's true frame rate (default 14.98; thesis: 14).",
            callback=_positive("frames per second", most=200),
        ),
    ] = None,
) -> None:
    """Serve a virtual SensoRHex on real transports (ptys, NatNet on 127.0.0.1) for lbds record."""
    import signal
    import threading

    from lbds.acquire.emulate import start_emulation
    from lbds.acquire.rig import check_rig_output, save_rig

    if natnet_port == 65535:
        raise ConfigError(
            "--natnet-port 65535: the data port (+1) would be 65536; give a lower one"
        )
    check_rig_output(rig_out)
    chosen = scenario(scenario_name, duration_s=duration, mocap_loss=mocap_loss, true_fps=true_fps)
    emulation = start_emulation(
        chosen, seed=seed, natnet_ports=(natnet_port, natnet_port + 1 if natnet_port else 0)
    )
    save_rig(emulation.rig, rig_out)
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    console.print(
        f"emulating {scenario_name}: rig file {rig_out}; each device starts streaming when "
        "lbds record opens it; Ctrl-C stops"
    )
    try:
        while not stop.wait(0.5) and not emulation.finished:
            pass
    finally:
        emulation.stop()
    console.print(f"emulators stopped: {json.dumps(emulation.counts())}")


@app.command("recover")
def recover_command(
    broken: Annotated[Path, typer.Argument(help="A truncated or damaged recording.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="The valid recording to write.")],
) -> None:
    """Rewrite a truncated or damaged recording, keeping every intact chunk around the damage."""
    from lbds.schemas.recording.recover import recover

    _output(out, option="--out", suffixes=(".mcap",), inputs=(broken,))
    report = recover(broken, out)
    lost = report.lost()
    table = Table("topic", "messages kept", "seconds kept", "messages lost")
    for topic, count in report.messages.items():
        table.add_row(topic, str(count), f"{report.covered_s(topic):.2f}", str(lost.get(topic, 0)))
    console.print(table)
    for line in report.lines():
        console.print(line, markup=False, highlight=False, soft_wrap=True)
    damage = "" if report.intact else f" around {len(report.damaged)} damaged range(s)"
    console.print(f"{out}: recovered{damage}")


@app.command("sync")
def sync_command(
    recording: Annotated[Path, typer.Argument(help="A recording (.mcap).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="The clock maps to write (.json).")],
    exposure_start_offset: Annotated[
        float,
        typer.Option(
            help="Seconds from the camera's timestamp to its exposure start (datasheet).",
            callback=_offset_s,
        ),
    ] = 0.0,
    plot: Annotated[
        Path | None, typer.Option(help="Also plot image vs gyro rotation before/after (PNG).")
    ] = None,
) -> None:
    """Map every stream's clock onto the host timeline and time the camera's exposures."""
    from lbds.dataset.camera_sync import synchronise

    _output(out, option="--out", suffixes=(".json",), inputs=(recording,))
    if plot is not None:
        _output(plot, option="--plot", suffixes=(".png", ".svg", ".pdf"), inputs=(recording, out))
    start = time.perf_counter()
    result = synchronise(recording, exposure_start_offset_s=exposure_start_offset)
    document = result.to_json()
    write_text(out, json.dumps(document, indent=1), inputs=(recording,))
    table = Table("stream", "rate", "offset [s]", title=f"{recording.name} → {out}")
    for name, clock in document["clocks"].items():
        table.add_row(name, f"{clock['rate']:.9f}", f"{clock['offset_s']:.6f}")
    console.print(table)
    quality = document.get("quality", {})
    if frames := quality.get("frames"):
        console.print(
            f"frames: {frames['matched']} matched, {frames['left_out']} left out; "
            f"{frames['pairs']} pairs, {frames['pairs_tracked']} tracked"
        )
    if shift := quality.get("shift"):
        console.print(
            f"image/gyro shift {shift['start_offset_s'] * 1e3:.1f} ms "
            f"(± {shift['shift_std_s'] * 1e3:.2f}), peak ratio {shift['peak_ratio']:.1f}, "
            f"correlation {shift['correlation']:.3f}, {shift['n_pairs']} pairs"
        )
    for note in document.get("notes", []):
        console.print(f"note: {note}")
    if plot is not None:
        if not result.curves:
            raise LbdsError(f"{recording}: no image/gyro curves to plot (no FOG or calibration)")
        from lbds.tools.plots import sync_plot

        sync_plot(result.curves, plot, title=f"{recording.name}: camera against FOG")
        console.print(f"plot: {plot}")
    console.print(f"synchronised in {time.perf_counter() - start:.1f} s")


@app.command("validate")
def validate_command(
    file: Annotated[Path, typer.Argument(help="A split (.h5).")],
) -> None:
    """Check a split against the layout in schemas/split_layout.json; exit 1 naming each problem."""
    from lbds.dataset.validate import validate_split

    if file.is_dir():
        raise ConfigError(f"{file}: is a folder; give a split file (.h5)")
    problems = validate_split(file)
    for problem in problems:
        err_console.print(f"{file}: {problem}", highlight=False, soft_wrap=True)
    if problems:
        raise LbdsError(f"{file}: {len(problems)} problem(s) against the split layout")
    console.print(f"{file}: valid lbds split")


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


def _parse_grid(text: str | None) -> tuple[int, int] | None:
    if text is None:
        return None
    try:
        gy, gx = (int(v) for v in text.lower().split("x"))
    except ValueError as err:
        raise ConfigError(f"--grid {text!r}: give rows x columns, e.g. 5x7") from err
    if not (1 <= gy <= 64 and 1 <= gx <= 64):
        raise ConfigError(f"--grid {text!r}: give 1 to 64 rows and columns")
    return gy, gx


class _Bars:
    """One rich progress bar per step name, for the library's ``progress(step, done, total)``."""

    def __init__(self, progress: Progress) -> None:
        self.progress = progress
        self.tasks: dict[str, Any] = {}

    def __call__(self, step: str, done: int, total: int) -> None:
        if step not in self.tasks:
            self.tasks[step] = self.progress.add_task(step, total=total or None)
        self.progress.update(self.tasks[step], completed=done, total=total or None)


@app.command("export")
def export_command(
    recordings: Annotated[
        list[Path], typer.Argument(help="Recordings (.mcap), one sequence each.")
    ],
    split: Annotated[str, typer.Option(help="The split's name: Sp02 … Sp13, zoom, SensoRHex.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="The split file to write (.h5).")],
    grid: Annotated[
        str | None,
        typer.Option(help="PSF grid, rows x columns (default 5x7; 1x1 for a sideways rail set)."),
    ] = None,
    sync: Annotated[
        list[Path] | None,
        typer.Option(help="Sync result per recording (default RUN.sync.json, else computed)."),
    ] = None,
) -> None:
    """Export recordings to a benchmark split: frames, exposures, PSF grids, corners, motion."""
    from lbds.dataset.export import export_split

    _output(out, option="--out", suffixes=(".h5", ".hdf5"), inputs=(*recordings, *(sync or [])))
    if sync and len(sync) != len(recordings):
        raise ConfigError(f"give one --sync per recording ({len(recordings)}), or none")
    with _progress() as progress:
        summary = export_split(
            recordings,
            split=split,
            out=out,
            grid=_parse_grid(grid),
            sync_paths=list(sync) if sync else None,
            progress=_Bars(progress),
        )
    frames = sum(summary.sequences.values())
    table = Table("sequence", "frames", "left out", title=f"{out} ({split})")
    for name, count in summary.sequences.items():
        table.add_row(name, str(count), str(summary.skipped[name]))
    console.print(table)
    for name, notes in summary.notes.items():
        for note in notes:
            console.print(f"note: {name}: {note}", markup=False, highlight=False)
    console.print(
        f"{out}: {frames} frames in {summary.seconds:.1f} s "
        f"({frames / max(summary.seconds, 1e-9):.1f} frames/s)"
    )


@app.command("build-benchmark")
def build_benchmark_command(
    out: Annotated[Path, typer.Option("--out", "-o", help="Folder for the splits.")] = Path(
        "splits"
    ),
    seed: Annotated[
        int, typer.Option(help="Random seed of every simulation (0 … 2³²−1).", callback=_seed)
    ] = 0,
    splits: Annotated[
        str | None, typer.Option(help="Comma-separated subset, e.g. Sp02,Sp05 (default all).")
    ] = None,
    scenes: Annotated[
        str | None,
        typer.Option(help="Rail scenes, comma-separated (default checkerboard,pebble,prismatic)."),
    ] = None,
    robot_duration: Annotated[
        float | None,
        typer.Option(
            help="Cut every robot run to this many seconds.",
            callback=_positive("seconds"),
        ),
    ] = None,
) -> None:
    """Simulate, sync and export every split (Sp02 … Sp13, zoom, SensoRHex); resumable."""
    from lbds.dataset.benchmark_build import SPLITS, build_benchmark

    create_folder(out)
    start = time.perf_counter()
    with _progress() as progress:
        written = build_benchmark(
            out,
            seed=seed,
            splits=splits.split(",") if splits else SPLITS,
            scenes=scenes.split(",") if scenes else None,
            robot_duration_s=robot_duration,
            progress=_Bars(progress),
        )
    for path in written:
        console.print(f"{path}: {path.stat().st_size / 2**20:.0f} MiB")
    console.print(f"{len(written)} splits in {out}/ after {time.perf_counter() - start:.0f} s")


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
