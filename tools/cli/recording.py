"""Commands on recordings: ``simulate``, ``info``, ``record``, ``emulate``, ``recover``."""

import dataclasses
import json
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from lbds.acquire.virtual_rig.scenarios import (
    LENSES,
    MAX_MOUNTING_ERROR_DEG,
    MAX_READOUT_S,
    SCENARIOS,
    SCENES,
    scenario,
)
from lbds.schemas.errors import ConfigError, LbdsError, OutputError
from lbds.schemas.recording.parts_writer import DEFAULT_MIN_FREE_BYTES
from lbds.schemas.recording.reader import Recording, describe
from lbds.tools.cli.app import app, console, err_console, new_progress
from lbds.tools.cli.options import (
    OUT,
    check_output,
    chunk_compression,
    fraction_below_one,
    options_named,
    port_number,
    positive_finite,
    seed_in_range,
)

#: The options of ``simulate`` (and ``demo``) for the scenario's and the simulation's arguments.
SIMULATE_OPTIONS = {
    **OUT,
    "duration_s": "--duration",
    "true_fps": "--true-fps",
    "mocap_loss": "--mocap-loss",
    "readout_s": "--readout",
    "mounting_error_deg": "--mounting-error",
    "rig_seed": "--rig-seed",
}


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
    lens: str | None = None,
    readout: float | None = None,
    mounting_error: float | None = None,
    rig_seed: int | None = None,
) -> Any:
    chosen = scenario(
        name,
        scene=scene,
        duration_s=duration,
        camera_mode=camera_mode,
        true_fps=true_fps,
        mocap_loss=mocap_loss,
        lens=lens,
        readout_s=readout,
        mounting_error_deg=mounting_error,
        rig_seed=rig_seed,
    )
    with new_progress() as progress:
        task = progress.add_task(f"simulating {name}", total=None)

        def report(_stage: str, done: int, total: int) -> None:
            progress.update(task, completed=done, total=total)

        from lbds.acquire.virtual_rig.simulate import simulate

        return simulate(chosen, out=out, seed=seed, progress=report)


def _lens(value: str) -> str:
    if value not in LENSES:
        raise typer.BadParameter(f"{value!r} is not one of {', '.join(LENSES)}")
    return value


def _at_most(unit: str, most: float) -> Callable[[float], float]:
    """A check for a finite option from 0 to ``most`` (0 included: the rig's default)."""

    def check(value: float) -> float:
        if not (math.isfinite(value) and 0.0 <= value <= most):
            raise typer.BadParameter(f"{value} is not a number of {unit} from 0 to {most:g}")
        return value

    return check


@app.command("simulate")
@options_named(SIMULATE_OPTIONS)
def simulate_command(
    scenario_name: Annotated[
        str, typer.Argument(metavar="SCENARIO", help=f"One of: {', '.join(SCENARIOS)}.")
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="The recording to write (.mcap).")],
    seed: Annotated[
        int,
        typer.Option(
            help="Random seed (0 … 2³²−1); same seed, same recording.", callback=seed_in_range
        ),
    ] = 0,
    duration: Annotated[
        float | None,
        typer.Option(
            help="Seconds of robot walk or of hand-held calibration (sensorhex, "
            "calib-checkerboard; default Table 4.3, 60 s).",
            callback=positive_finite("seconds"),
        ),
    ] = None,
    scene: Annotated[str | None, typer.Option(help=f"One of: {', '.join(SCENES)}.")] = None,
    camera_mode: Annotated[str | None, typer.Option(help="1280x960 (default) or 1024x768.")] = None,
    true_fps: Annotated[
        float | None,
        typer.Option(
            help="True camera frame rate (sensorhex; default 14.98 of nominal 15; thesis: 14).",
            callback=positive_finite("frames per second", most=200),
        ),
    ] = None,
    mocap_loss: Annotated[
        float | None,
        typer.Option(
            help="Fraction of mocap frames lost (sensorhex; default 0.1).",
            callback=fraction_below_one,
        ),
    ] = None,
    lens: Annotated[
        str,
        typer.Option(
            help="The camera's lens: pinhole (the thesis's), radtan (the 8 mm lens's barrel "
            "distortion) or fisheye (equidistant, 145° diagonal).",
            callback=_lens,
        ),
    ] = "pinhole",
    readout: Annotated[
        float,
        typer.Option(
            help="Rolling shutter: seconds to read out the whole frame (0: global shutter).",
            callback=_at_most("seconds", MAX_READOUT_S),
        ),
    ] = 0.0,
    mounting_error: Annotated[
        float,
        typer.Option(
            help="Degrees by which the FOG's and the IMU's true mountings are off the drawn ones "
            "(random axes from --rig-seed); the recording keeps the drawn ones.",
            callback=_at_most("degrees", MAX_MOUNTING_ERROR_DEG),
        ),
    ] = 0.0,
    rig_seed: Annotated[
        int,
        typer.Option(
            help="Seed of the rig itself (its mounting error), not of the run (0 … 2³²−1).",
            callback=seed_in_range,
        ),
    ] = 0,
) -> None:
    """Record a run of the virtual rig: OUT.mcap, plus OUT.truth.json/.npz (ground truth).

    The truth's "calibration" is the rig's true one (lens, rolling shutter, mounting); the
    recording carries the uncalibrated one a rig file holds ("recorded_calibration").
    """
    check_output(out, option="--out", suffixes=(".mcap",))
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
        lens=lens,
        readout=readout,
        mounting_error=mounting_error,
        rig_seed=rig_seed,
    )
    elapsed = time.perf_counter() - start
    console.print(
        f"{result.recording}: {result.frames} frames, {sum(result.message_counts.values())} "
        f"messages, {result.duration_s:.1f} s simulated in {elapsed:.1f} s; truth: {result.truth}"
    )


def info_table(info: dict[str, Any]) -> None:
    console.print(
        f"[bold]{info['file']}[/bold]  {info['size_bytes'] / 1e6:.1f} MB, "
        f"{info['duration_s']:.2f} s, {info['messages']} messages in {info['chunks']} chunks"
    )
    table = Table("topic", "type", "messages", "rate [Hz]")
    for t in info["topics"]:
        table.add_row(t["topic"], t["type"], str(t["messages"]), f"{t['rate_hz']:.2f}")
    console.print(table)
    if "parts" in info:
        parts = Table("part", "from [s]", "to [s]", "messages", "MB")
        for part in info["parts"]:
            parts.add_row(
                Path(part["file"]).name,
                f"{(part['start_ns'] - info['start_ns']) / 1e9:.2f}",
                f"{(part['end_ns'] - info['start_ns']) / 1e9:.2f}",
                str(part["messages"]),
                f"{part['size_bytes'] / 1e6:.1f}",
            )
        console.print(parts)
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
    files: Annotated[
        list[Path],
        typer.Argument(
            metavar="FILE...",
            help="A recording (.mcap), the manifest of a recording in parts (.parts.json) or "
            "several of its parts (read as one), or a split (.h5).",
        ),
    ],
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON instead of tables.")] = False,
) -> None:
    """Summarise a recording (topics, counts, rates, metadata) or a split (its sequences)."""
    file = files[0]
    if len(files) > 1:
        _show_recording(files, as_json=as_json)
        return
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
    _show_recording(file, as_json=as_json)


def _show_recording(source: Path | list[Path], *, as_json: bool) -> None:
    with Recording(source) as recording:
        info = describe(recording)
        if as_json:
            sys.stdout.write(json.dumps(info, indent=1) + "\n")
        else:
            info_table(info)
        recording.metadata()  # shown as stored above; now say what is wrong with it, if anything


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
@options_named(
    {**OUT, "adaptive_exposure": "--adaptive-exposure"},
    {
        "overwrite": " (--overwrite: replaced once the new recording has data)",
        "min_free_bytes": " (--min-free MB)",
    },
)
def record_command(
    rig: Annotated[Path, typer.Option("--rig", help="The rig file (YAML).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="The recording to write (.mcap).")],
    duration: Annotated[
        float | None,
        typer.Option(
            help="Stop after this many seconds (default: Ctrl-C).",
            callback=positive_finite("seconds"),
        ),
    ] = None,
    overwrite: Annotated[
        bool,
        typer.Option(
            "--overwrite", help="Replace an existing --out, once the new recording has data."
        ),
    ] = False,
    adaptive_exposure: Annotated[
        float | None,
        typer.Option(
            "--adaptive-exposure",
            metavar="MAX_BLUR_PX",
            help="Set the camera's exposure (and gain) from the gyro so that the predicted blur "
            "stays under this many pixels (never longer than the rig file's exposure).",
            callback=positive_finite("pixels", most=1000),
        ),
    ] = None,
    split_duration: Annotated[
        float | None,
        typer.Option(
            "--split-duration",
            metavar="S",
            help="Write OUT_0000.mcap, OUT_0001.mcap, ... and OUT.parts.json, a new part every "
            "S seconds; every command takes the .parts.json as the recording.",
            callback=positive_finite("seconds"),
        ),
    ] = None,
    split_size: Annotated[
        float | None,
        typer.Option(
            "--split-size",
            metavar="MB",
            help="Also (or instead) start a new part once one holds this many MB.",
            callback=positive_finite("MB"),
        ),
    ] = None,
    min_free: Annotated[
        float,
        typer.Option(
            "--min-free",
            metavar="MB",
            help="End the recording cleanly (finalised, exit 1) when the disk has less free "
            "space than this many MB or twice a second's writing; 0 turns the guard off.",
            callback=_at_most("MB", 1e12),
        ),
    ] = DEFAULT_MIN_FREE_BYTES / 1e6,
    compression: Annotated[
        str | None,
        typer.Option(
            metavar="CODEC",
            callback=chunk_compression,
            help="Chunk compression: zstd (level 1), zstd:LEVEL (1-22), lz4 or none "
            "(default: the rig file's compression:, else zstd).",
        ),
    ] = None,
) -> None:
    """Record every device of a rig into one MCAP file (or numbered parts with a manifest);
    Ctrl-C or SIGTERM finalise it."""
    import signal

    from lbds.acquire.recorder import Recorder
    from lbds.acquire.rig import load_rig
    from lbds.schemas.recording.compression import ChunkCompression

    codec = None if compression is None else ChunkCompression.parse(compression)
    check_output(out, option="--out", suffixes=(".mcap",), inputs=(rig,))
    _wait_for(rig, seconds=RIG_WAIT_S)
    loaded = load_rig(rig)
    recorder = Recorder(
        loaded if codec is None else dataclasses.replace(loaded, compression=codec),
        out,
        duration_s=duration,
        overwrite=overwrite,
        adaptive_exposure=adaptive_exposure,
        split_duration_s=split_duration,
        split_bytes=None if split_size is None else max(1, round(split_size * 1e6)),
        min_free_bytes=round(min_free * 1e6),
    )
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: recorder.stop())
    record_with_live_view(recorder, out)


RIG_WAIT_S = 15.0


def _parts_of(recording: Path) -> list[Path]:
    """The parts a manifest lists (none for a plain recording)."""
    from lbds.schemas.recording.parts import is_manifest, recording_files

    return recording_files(recording) if is_manifest(recording) else []


def _wait_for(path: Path, *, seconds: float) -> None:
    """Give a rig file that ``lbds emulate`` is about to write a few seconds to appear."""
    if path.exists():
        return
    err_console.print(f"lbds record: waiting up to {seconds:.0f} s for {path} to appear")
    deadline = time.monotonic() + seconds
    while not path.exists() and time.monotonic() < deadline:
        time.sleep(0.1)


def record_with_live_view(recorder: Any, out: Path) -> None:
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
    written = getattr(recorder, "written", out)
    parts = f" in {len(written_parts)} parts" if (written_parts := _parts_of(written)) else ""
    console.print(
        f"{written}: {sum(s.samples for s in final)} samples from {len(final)} devices{parts}, "
        f"recorder-side losses: {dropped}"
    )
    if dropped:
        raise LbdsError(f"{out}: the recorder dropped {dropped} samples (see /diagnostics)")


@app.command("emulate")
@options_named(
    {
        "rig_out": "--rig-out",
        "duration_s": "--duration",
        "true_fps": "--true-fps",
        "mocap_loss": "--mocap-loss",
    }
)
def emulate_command(
    scenario_name: Annotated[
        str, typer.Argument(metavar="SCENARIO", help="A sensorhex-* scenario.")
    ],
    rig_out: Annotated[Path, typer.Option("--rig-out", help="The rig file to write (YAML).")],
    seed: Annotated[
        int,
        typer.Option(help="Random seed of the virtual run (0 … 2³²−1).", callback=seed_in_range),
    ] = 0,
    duration: Annotated[
        float | None,
        typer.Option(help="Seconds of walk to serve.", callback=positive_finite("seconds")),
    ] = None,
    mocap_loss: Annotated[
        float | None,
        typer.Option(
            help="Fraction of NatNet frames the server drops.", callback=fraction_below_one
        ),
    ] = None,
    natnet_port: Annotated[
        int,
        typer.Option(help="Motive's command port (data: +1; 0: free ports).", callback=port_number),
    ] = 1510,
    true_fps: Annotated[
        float | None,
        typer.Option(
            help="The camera's true frame rate (default 14.98; thesis: 14).",
            callback=positive_finite("frames per second", most=200),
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
    try:
        save_rig(emulation.rig, rig_out)
    except BaseException:
        emulation.stop()  # its threads would keep the process alive after the error
        raise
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
@options_named(OUT, {"overwrite": " (--overwrite: replaced once every part is recovered)"})
def recover_command(
    broken: Annotated[
        Path,
        typer.Argument(help="A truncated or damaged recording, or a RUN.parts.json."),
    ],
    out: Annotated[
        Path,
        typer.Option(
            "--out", "-o", help="The valid recording to write (.mcap; .parts.json for a manifest)."
        ),
    ],
    overwrite: Annotated[
        bool,
        typer.Option(
            "--overwrite",
            help="Replace an existing --out (and its numbered parts), once the whole new "
            "recording is recovered.",
        ),
    ] = False,
) -> None:
    """Rewrite a truncated or damaged recording, keeping every intact chunk around the damage;
    given a manifest, every part of it (OUT_0000.mcap, ... and OUT.parts.json)."""
    from lbds.schemas.recording.parts import is_manifest
    from lbds.schemas.recording.recover import recover, recover_parts

    if is_manifest(broken):
        check_output(out, option="--out", suffixes=(".json",), inputs=(broken,))
        for path, part_report in recover_parts(broken, out, overwrite=overwrite):
            _recover_report(path, part_report)
        console.print(f"{out}: the manifest of the recovered parts")
        return
    check_output(out, option="--out", suffixes=(".mcap",), inputs=(broken,))
    if out.exists() and not overwrite:
        raise OutputError(
            f"--out {out}: exists; give a new name, or --overwrite (replaced once the recovered "
            "recording is complete)"
        )
    _recover_report(out, recover(broken, out))


def _recover_report(out: Path, report: Any) -> None:
    lost = report.lost()
    table = Table("topic", "messages kept", "seconds kept", "messages lost")
    for topic, count in report.messages.items():
        table.add_row(topic, str(count), f"{report.covered_s(topic):.2f}", str(lost.get(topic, 0)))
    console.print(table)
    for line in report.lines():
        console.print(line, markup=False, highlight=False, soft_wrap=True)
    damage = "" if report.intact else f" around {len(report.damaged)} damaged range(s)"
    console.print(f"{out}: recovered{damage}")
