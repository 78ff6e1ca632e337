"""``lbds import``: a ROS 1 / ROS 2 bag, an ASL folder or a video with its Gyroflow gyro log as an
lbds recording."""

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from lbds.tools.cli.app import ProgressBars, app, console, err_console, new_progress
from lbds.tools.cli.options import OUT, check_output, chunk_compression, options_named

#: The options of ``import`` for :func:`lbds.dataset.importers.import_recording`'s arguments.
IMPORT_OPTIONS = {
    **OUT,
    "exposure_s": "--exposure",
    "image": "--image",
    "imu": "--imu",
    "pose": "--pose",
    "camera_info": "--camera-info",
    "calibration_file": "--calibration",
    "gyro_log": "--gyro",
}
#: What each option gives, after a message that it would remedy.
IMPORT_REMEDIES = {
    "exposure_s": " with --exposure SECONDS",
    "image": " with --image TOPIC",
    "imu": " with --imu TOPIC",
    "pose": " with --pose TOPIC",
    "camera_info": " with --camera-info TOPIC",
    "calibration": " with --calibration FILE",
    "gyro_log": " with --gyro FILE.gcsv",
}


@app.command("import")
@options_named(IMPORT_OPTIONS, IMPORT_REMEDIES)
def import_command(
    source: Annotated[
        Path,
        typer.Argument(
            help="A ROS 1 bag (.bag), a ROS 2 bag (folder: sqlite3 or MCAP; or a .mcap file), an "
            "ASL / EuRoC folder (cam0/data.csv, imu0/data.csv, …) or a video (.mp4, .mov, .mkv, "
            "…) with its Gyroflow gyro log (--gyro), or a GoPro clip with its own GPMF telemetry."
        ),
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="The recording to write (.mcap).")],
    exposure: Annotated[
        float | None,
        typer.Option(
            help="The camera's exposure time, seconds (a GoPro clip states each frame's own; "
            "no other source states it)."
        ),
    ] = None,
    gyro: Annotated[
        Path | None,
        typer.Option(
            help="A video's Gyroflow gyro log (.gcsv); default: the .gcsv beside the video with "
            "its stem (clip.mp4 → clip.gcsv)."
        ),
    ] = None,
    image: Annotated[
        str | None,
        typer.Option(help="Image topic (Image or CompressedImage; ASL: the camera folder)."),
    ] = None,
    imu: Annotated[
        str | None, typer.Option(help="sensor_msgs/msg/Imu topic (ASL: the IMU folder).")
    ] = None,
    pose: Annotated[
        str | None,
        typer.Option(
            help="PoseStamped, TransformStamped or Odometry topic: the mocap pose "
            "(ASL: vicon0, state_groundtruth_estimate0)."
        ),
    ] = None,
    camera_info: Annotated[
        str | None, typer.Option(help="sensor_msgs/msg/CameraInfo topic (the calibration).")
    ] = None,
    calibration: Annotated[
        Path | None,
        typer.Option(
            help="Calibration record (lbds calibrate's YAML/JSON) laid over the source's own."
        ),
    ] = None,
    compression: Annotated[
        str,
        typer.Option(
            metavar="CODEC",
            callback=chunk_compression,
            help="The recording's chunk compression: zstd (level 1), zstd:LEVEL (1-22), lz4 "
            "or none.",
        ),
    ] = "zstd",
) -> None:
    """Import a ROS bag, an ASL folder or a video + .gcsv as a recording (source: imported)."""
    from lbds.dataset.importers import TopicChoice, import_recording
    from lbds.schemas.recording.compression import ChunkCompression

    codec = ChunkCompression.parse(compression)

    # A folder is compared file by file once it is known to be a bag or an ASL folder (by
    # import_recording), not walked here whatever it is.
    folder = source.is_dir()
    check_output(out, option="--out", suffixes=(".mcap",),
                 inputs=(None if folder else source, calibration, gyro))  # fmt: skip
    choice = TopicChoice(image=image, imu=imu, pose=pose, camera_info=camera_info)
    with new_progress() as progress:
        summary = import_recording(
            source, out=out, exposure_s=exposure, choice=choice, calibration_file=calibration,
            gyro_log=gyro, compression=codec, progress=ProgressBars(progress),
        )  # fmt: skip
    table = Table("role", "source stream", title=f"{source} ({summary.kind}) → {out}")
    for role, stream in summary.topics.items():
        table.add_row(role, stream)
    console.print(table)
    counts = ", ".join(f"{topic} {count}" for topic, count in summary.counts.items())
    console.print(f"{out}: {counts} in {summary.seconds:.1f} s")
    for note in summary.notes:
        err_console.print(f"note: {note}", highlight=False, markup=False)
