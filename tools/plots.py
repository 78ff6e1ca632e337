"""Pictures of a recording that people would rather look at than numbers.

Matplotlib with the Agg backend (no display needed); every function writes one PNG.
"""

import logging
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import cv2
import matplotlib.pyplot as plt
import numpy as np
from scipy.spatial.transform import Rotation

from lbds.schemas import topics
from lbds.schemas.errors import OutputError, RecordingError
from lbds.schemas.images import image_array
from lbds.schemas.outputs import atomic_output
from lbds.schemas.recording.reader import Recording
from lbds.schemas.recording.streams import read_sensor_streams

log = logging.getLogger(__name__)


def save_figure(fig: Any, out: Path, *, option: str = "--plot", **options: Any) -> None:
    """Save and close a matplotlib figure all at once (:func:`~lbds.schemas.outputs.atomic_output`).

    Raises:
        OutputError: the format is unknown, or the file cannot be written.
    """
    fmt = out.suffix.lstrip(".").lower() or "png"
    if fmt not in fig.canvas.get_supported_filetypes():
        plt.close(fig)
        raise OutputError(f"{option} {out}: unknown image format .{fmt}; give a .png or .svg name")
    try:
        with atomic_output(out, label=option) as temporary:
            fig.savefig(temporary, format=fmt, **({"dpi": 110} | options))
    finally:
        plt.close(fig)


def contact_sheet(recording: Recording, out: Path, *, frames: int = 12, columns: int = 4) -> Path:
    """Evenly spaced camera frames of the run with their frame id and receive time."""
    total = recording.topics.get(topics.CAMERA_IMAGE.name)
    if total is None or total.message_count == 0:
        raise RecordingError(f"{recording.path}: no camera frames to show")
    wanted = set(np.linspace(0, total.message_count - 1, frames).round().astype(int).tolist())
    tiles = []
    for index, item in enumerate(recording.messages([topics.CAMERA_IMAGE])):
        if index not in wanted:
            continue
        msg = item.message
        image = image_array(msg)
        tile = cv2.resize(image, (320, 240), interpolation=cv2.INTER_AREA)
        code = cv2.COLOR_GRAY2BGR if tile.ndim == 2 else cv2.COLOR_RGB2BGR
        tile = cv2.cvtColor(tile, code)
        t = (item.log_time_ns - recording.start_ns) / 1e9
        label = f"#{item.sequence}  t={t:.2f}s"
        cv2.putText(tile, label, (6, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 3)
        cv2.putText(tile, label, (6, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (80, 255, 80), 1)
        tiles.append(tile)
    while len(tiles) % columns:
        tiles.append(np.zeros_like(tiles[0]))
    rows = [np.hstack(tiles[i : i + columns]) for i in range(0, len(tiles), columns)]
    ok, encoded = cv2.imencode(out.suffix or ".png", np.vstack(rows))
    if not ok:
        raise OutputError(f"{out}: OpenCV cannot write this image type; give a .png or .jpg name")
    with atomic_output(out, label="contact sheet") as temporary:
        temporary.write_bytes(encoded.tobytes())
    return out


def motion_plot(recording: Recording, out: Path) -> Path:
    """The run's motion streams over time, with the camera frames' receive times marked."""
    streams = read_sensor_streams(recording, imu_topics=[])
    t0 = recording.start_ns
    panels: list[tuple[str, np.ndarray, np.ndarray, list[str]]] = []
    if streams.fog is not None:
        fog = streams.fog
        panels.append(
            ("FOG angle [deg]", fog.log_time_ns, np.rad2deg(fog.angle_rad), ["x", "y", "z"])
        )
    if streams.gx1 is not None:
        imu = streams.gx1
        panels.append(
            (
                "IMU rate [deg/s]",
                imu.log_time_ns,
                np.rad2deg(imu.angular_velocity_rad_s),
                ["x", "y", "z"],
            )
        )
    if streams.mocap is not None:
        mocap = streams.mocap
        seen = np.all(np.isfinite(mocap.orientation_xyzw), axis=1)
        euler = Rotation.from_quat(mocap.orientation_xyzw[seen]).as_euler("YXZ", degrees=True)
        panels.append(
            (
                "mocap orientation [deg]",
                mocap.log_time_ns[seen],
                euler,
                ["yaw (y)", "pitch (x)", "roll (z)"],
            )
        )
    if streams.rail is not None:
        rail = streams.rail
        values = np.stack([rail.position_m * 100, rail.velocity_setpoint_m_s * 100], axis=1)
        panels.append(
            ("rail", rail.log_time_ns, values, ["position [cm]", "speed set-point [cm/s]"])
        )
    frames = np.zeros(0, np.int64) if streams.camera is None else streams.camera.log_time_ns
    fig, axes = plt.subplots(max(len(panels), 1), 1, figsize=(11, 2.6 * max(len(panels), 1)),
                             sharex=True, squeeze=False)  # fmt: skip
    for ax, (title, t, values, labels) in zip(axes[:, 0], panels, strict=False):
        seconds = (t - t0) / 1e9
        for column, label in enumerate(labels):
            ax.plot(seconds, values[:, column], lw=0.8, label=label)
        for f in (frames - t0) / 1e9:
            ax.axvline(f, color="0.85", lw=0.5, zorder=0)
        ax.set_ylabel(title)
        ax.legend(loc="upper right", fontsize=8, ncol=len(labels))
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("host time since the first message [s]  (grey: camera frames received)")
    fig.suptitle(str(recording.path.name))
    fig.tight_layout()
    save_figure(fig, out)
    return out


def sync_plot(
    curves: dict[str, np.ndarray], out: Path, *, title: str, gyro: str = "the gyro"
) -> Path:
    """Image rotation against the gyro's prediction per frame pair, before and after the
    alignment (the thesis's Fig. 4.19 / 4.20, with rotation magnitudes for flow averages).

    Args:
        curves: ``SyncResult.curves``: t_s (P,), image, gyro_before, gyro_after (P, 3) rad.
        gyro: the rotation source's name in the legend (``FOG``, ``IMU``, an Imu topic).
    """
    t = curves["t_s"]
    image = np.rad2deg(np.linalg.norm(curves["image"], axis=1))
    fig, axes = plt.subplots(2, 1, figsize=(11, 5.5), sharex=True, sharey=True)
    for ax, key, label in (
        (axes[0], "gyro_before", "before: frames at their receive time, no exposure model"),
        (axes[1], "gyro_after", "after: synchronised exposure windows"),
    ):
        predicted = np.rad2deg(np.linalg.norm(curves[key], axis=1))
        ax.plot(t, predicted, color="tab:red", lw=0.9, label=f"from {gyro}")
        ax.plot(t, image, color="tab:blue", lw=0.9, label="from the images")
        ax.set_title(label, fontsize=10)
        ax.set_ylabel("rotation per frame [deg]")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("host time [s]")
    fig.suptitle(title)
    fig.tight_layout()
    save_figure(fig, out)
    return out
