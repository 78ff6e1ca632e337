"""Commands from recordings to splits: ``sync``, ``validate``, ``export``, ``build-benchmark``."""

import enum
import json
import time
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from lbds.schemas.errors import ConfigError, LbdsError
from lbds.schemas.outputs import create_folder, write_text
from lbds.tools.cli.app import (
    ProgressBars,
    app,
    console,
    err_console,
    keep_on_interrupt,
    new_progress,
)
from lbds.tools.cli.options import (
    OUT,
    check_output,
    offset_within_1s,
    options_named,
    positive_finite,
    seed_in_range,
)


class TimingModel(enum.StrEnum):
    """``lbds sync --timing`` (:mod:`lbds.dataset.camera_sync`, "Timing models")."""

    envelope = "envelope"
    stamp = "stamp"


#: What ``--calibration`` and ``--gyro`` give, after a message that they would remedy.
SYNC_REMEDIES = {
    "calibration": " with --calibration FILE",
    "gyro_topic": " with --gyro TOPIC",
    "timing": " with --timing envelope or --timing stamp",
}


@app.command("sync")
@options_named(
    {
        **OUT,
        "gyro_topic": "--gyro",
        "exposure_start_offset_s": "--exposure-start-offset",
        "timing": "--timing",
        "search_s": "--search",
    },
    SYNC_REMEDIES,
)
def sync_command(
    recording: Annotated[Path, typer.Argument(help="A recording (.mcap, or a RUN.parts.json).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="The clock maps to write (.json).")],
    exposure_start_offset: Annotated[
        float,
        typer.Option(
            help="Seconds from the camera's timestamp to its exposure start (datasheet).",
            callback=offset_within_1s,
        ),
    ] = 0.0,
    plot: Annotated[
        Path | None, typer.Option(help="Also plot image vs gyro rotation before/after (PNG).")
    ] = None,
    calibration: Annotated[
        list[Path] | None,
        typer.Option(
            help="Calibration file laid over the recording's record (repeatable, in order)."
        ),
    ] = None,
    gyro: Annotated[
        str | None,
        typer.Option(
            help="Rotation source topic: /fog, /imu/raw or a sensor_msgs/msg/Imu topic "
            "(default: the FOG, else the 3DM-GX1, else the only sensor_msgs/msg/Imu topic)."
        ),
    ] = None,
    timing: Annotated[
        TimingModel | None,
        typer.Option(
            help="Timing model instead of the image/gyro alignment: envelope (each exposure "
            "ends as its frame arrives) or stamp (each starts at its frame's stamp); both "
            "moved by --exposure-start-offset. Needed when the recording has no gyro.",
            case_sensitive=False,
        ),
    ] = None,
    search: Annotated[
        float,
        typer.Option(
            help="Half-width of the image/gyro shift search, seconds (a video's gyro log can "
            "start seconds away).",
            min=0.01,
            max=60.0,
        ),
    ] = 2.0,
) -> None:
    """Map every stream's clock onto the host timeline and time the camera's exposures."""
    from lbds.dataset.camera_sync import synchronise

    files = list(calibration or [])
    check_output(out, option="--out", suffixes=(".json",), inputs=(recording, *files))
    if plot is not None:
        check_output(
            plot, option="--plot", suffixes=(".png", ".svg", ".pdf"),
            inputs=(recording, out, *files),
        )  # fmt: skip
    start = time.perf_counter()
    calibration = None
    if files:  # resolved once, as export resolves it (the sync file carries its hash)
        from lbds.schemas.calibration import resolve_calibration
        from lbds.schemas.recording.reader import Recording
        from lbds.schemas.topics import META_CALIBRATION

        with Recording(recording) as rec:
            recorded = rec.metadata().get(META_CALIBRATION)
        calibration = resolve_calibration(recorded, files, source=str(recording))
    result = synchronise(
        recording, exposure_start_offset_s=exposure_start_offset, calibration=calibration,
        gyro_topic=gyro, timing=None if timing is None else timing.value, search_s=search,
    )  # fmt: skip
    document = result.to_json()
    write_text(out, json.dumps(document, indent=1), inputs=(recording,))
    table = Table("stream", "rate", "offset [s]", title=f"{recording.name} → {out}")
    for name, clock in document["clocks"].items():
        table.add_row(name, f"{clock['rate']:.9f}", f"{clock['offset_s']:.6f}")
    console.print(table)
    quality = document.get("quality", {})
    if frames := quality.get("frames"):
        pairs = (  # a camera sync's image pairs; a rail sync matches triggers, no pairs
            f"; {frames['pairs']} pairs, {frames['pairs_tracked']} tracked" if "pairs" in frames
            else ""
        )  # fmt: skip
        console.print(
            f"frames: {frames['matched']} matched, {frames['left_out']} left out" + pairs
            + (f"; {frames['outside_gyro']} outside the gyro record"
               if frames.get("outside_gyro") else "")
        )  # fmt: skip
    if shift := quality.get("shift"):
        console.print(
            f"image/gyro shift {shift['start_offset_s'] * 1e3:.1f} ms "
            f"(± {shift['shift_std_s'] * 1e3:.2f}), peak ratio {shift['peak_ratio']:.1f}, "
            f"correlation {shift['correlation']:.3f}, {shift['n_pairs']} pairs"
            f" against {quality.get('rotation_source') or 'the gyro'}"
        )
    if ci := document["camera"].get("exposure_start_ci_s"):
        offset = document["clocks"]["camera"]["offset_s"]
        given = document["camera"]["exposure_start_offset_s"]
        console.print(
            f"camera exposure start offset {offset + given:.6f} s, "
            f"{document['camera']['exposure_start_ci_level'] * 100:.0f} % interval "
            f"{ci[0]:.6f} … {ci[1]:.6f} s (± {(ci[1] - ci[0]) / 2 * 1e3:.2f} ms)"
        )
    console.print(f"timing model: {result.timing_model}")
    for note in document.get("notes", []):
        console.print(f"note: {note}")
    if plot is not None and not result.curves:  # the sync is written: a warning, not a failure
        err_console.print(
            f"warning: --plot {plot} not written: timing model {result.timing_model} has no "
            "image/gyro curves to plot",
            markup=False, highlight=False, soft_wrap=True,
        )  # fmt: skip
    elif plot is not None:
        from lbds.schemas.recording.rotation_source import source_of_topic
        from lbds.tools.plots import sync_plot

        label = source_of_topic(result.rotation_source).label
        sync_plot(
            result.curves, plot, title=f"{recording.name}: camera against {label}", gyro=label
        )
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


@app.command("export")
@options_named(
    {
        **OUT,
        "split": "--split",
        "grid": "--grid",
        "sync_paths": "--sync",
        "calibration_files": "--calibration",
    },
    {"calibration": " with --calibration FILE", "gyro_topic": " (lbds sync --gyro TOPIC)"},
)
def export_command(
    recordings: Annotated[
        list[Path],
        typer.Argument(help="Recordings (.mcap, or a RUN.parts.json), one sequence each."),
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
    calibration: Annotated[
        list[Path] | None,
        typer.Option(
            "--calibration",
            help="Calibration file (lbds calibrate: camera.yaml, rig-calibration.yaml) laid "
            "over every recording's calibration; repeat to lay several, in order.",
        ),
    ] = None,
) -> None:
    """Export recordings to a benchmark split: frames, exposures, PSF grids, corners, motion."""
    from lbds.dataset.export import export_split

    check_output(
        out,
        option="--out",
        suffixes=(".h5", ".hdf5"),
        inputs=(*recordings, *(sync or []), *(calibration or [])),
    )
    if sync and len(sync) != len(recordings):
        raise ConfigError(f"give one --sync per recording ({len(recordings)}), or none")
    with new_progress() as progress:
        summary = export_split(
            recordings,
            split=split,
            out=out,
            grid=_parse_grid(grid),
            sync_paths=list(sync) if sync else None,
            calibration_files=list(calibration or []),
            progress=ProgressBars(progress),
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
@options_named()
def build_benchmark_command(
    out: Annotated[Path, typer.Option("--out", "-o", help="Folder for the splits.")] = Path(
        "splits"
    ),
    seed: Annotated[
        int,
        typer.Option(help="Random seed of every simulation (0 … 2³²−1).", callback=seed_in_range),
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
            callback=positive_finite("seconds"),
        ),
    ] = None,
) -> None:
    """Simulate, sync and export every split (Sp02 … Sp13, zoom, SensoRHex); resumable."""
    from lbds.dataset.benchmark_build import SPLITS, build_benchmark

    create_folder(out, label="--out")
    keep_on_interrupt(f"the splits finished so far are kept in {out}/; run it again to resume")
    start = time.perf_counter()
    with new_progress() as progress:
        written = build_benchmark(
            out,
            seed=seed,
            splits=splits.split(",") if splits else SPLITS,
            scenes=scenes.split(",") if scenes else None,
            robot_duration_s=robot_duration,
            progress=ProgressBars(progress),
        )
    for path in written:
        console.print(f"{path}: {path.stat().st_size / 2**20:.0f} MiB")
    console.print(f"{len(written)} splits in {out}/ after {time.perf_counter() - start:.0f} s")
