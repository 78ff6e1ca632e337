"""``lbds calibrate camera-imu``: each gyro's rotation, time offset and bias against the camera."""

# R is a matrix, as in the thesis.
# ruff: noqa: N806

import math
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
import yaml
from rich.table import Table

from lbds.schemas.outputs import write_text
from lbds.tools.cli.app import ProgressBars, console, new_progress
from lbds.tools.cli.calibrate import calibrate_app
from lbds.tools.cli.options import OUT, check_output, options_named, positive_finite

if TYPE_CHECKING:
    from lbds.dataset.calibration.camera_imu import CameraGyroCalibration

__all__ = ["calibrate_app", "camera_imu_command", "rig_calibration_record"]


def _resamples(value: int) -> int:
    if not 0 <= value <= 10_000:
        raise typer.BadParameter(f"{value} is outside 0 … 10000 (0: the Jacobian's σ only)")
    return value


def rig_calibration_record(
    result: "CameraGyroCalibration", *, stream: str, source: str, gyro_source: str
) -> dict[str, Any]:
    """The ``rig-calibration.yaml`` fields of a fit (plain lists and floats)."""
    fit = {
        "stream": stream,
        "source": source,
        "gyro_source": gyro_source,
        "pairs_outliers": result.pairs_outliers,
        "coarse_offset_s": result.coarse_offset_s,
        "peak_ratio": result.peak_ratio,
        "excitation": result.excitation,
        "sigma_jacobian": result.jacobian_sigma,
        "sigma_bootstrap": result.bootstrap_sigma,
        "bootstrap_resamples": result.bootstrap_resamples,
        "rotation_sigma_from_camera_deg": [float(v) for v in result.camera_sigma_deg],
    }
    return {
        "sign_convention": _sign_convention(stream),
        f"R_camera_{stream}": [[float(v) for v in row] for row in result.R_camera_gyro],
        "time_offset_s": float(result.time_offset_s),
        "gyro_bias_rad_s": [float(v) for v in result.gyro_bias_rad_s],
        "rotation_sigma_deg": [float(v) for v in result.rotation_sigma_deg],
        "time_offset_sigma_s": float(result.time_offset_sigma_s),
        "gyro_bias_sigma_rad_s": [float(v) for v in result.gyro_bias_sigma_rad_s],
        "residual_rms_rad_s": float(result.residual_rms_rad_s),
        "views_used": int(result.views_used),
        "pairs_used": int(result.pairs_used),
        "camera_imu_fit": fit,
    }


def _principal_point_sigma(record: dict[str, Any]) -> tuple[float, float] | None:
    """σ of cx, cy from a camera file ``lbds calibrate camera`` wrote (its intrinsics_sigma)."""
    sigma = record.get("intrinsics_sigma")
    if not isinstance(sigma, dict):
        return None
    try:
        values = (float(sigma["cx"]), float(sigma["cy"]))
    except (TypeError, KeyError, ValueError):
        return None
    return values if all(math.isfinite(v) and v >= 0 for v in values) else None


def _sign_convention(stream: str) -> str:
    from lbds.dataset.calibration.camera_imu import SIGN_CONVENTION

    return SIGN_CONVENTION.replace("R_camera_<gyro>", f"R_camera_{stream}")


_HEADER = """\
# lbds calibrate camera-imu: the gyro's rotation into the camera, time offset and bias.
# R_camera_{stream} maps gyro axes to camera axes (omega_camera = R @ (omega_gyro - bias));
# t_gyro = t_camera + time_offset_s: add time_offset_s to a frame's camera time (row 0 for a
# rolling shutter) to get the gyro-clock instant it shows. Sigmas are 1-sigma, from resampling
# the view pairs (the Jacobian's too under camera_imu_fit); the rotation's includes the camera
# file's principal-point sigma when it has one (rotation_sigma_from_camera_deg).
"""


@calibrate_app.command("camera-imu")
@options_named(
    {**OUT, "target": "--target"},
    {"target": " (--target SPEC)", "gyro": " with --gyro FILE"},
)
def camera_imu_command(
    source: Annotated[
        Path,
        typer.Argument(help="Detections CSV (.csv, .csv.gz, with --gyro FILE) or a recording."),
    ],
    camera: Annotated[
        Path, typer.Option(help="The camera's calibration (YAML/JSON: camera_matrix, lens…).")
    ],
    target: Annotated[
        str,
        typer.Option(help="The target, e.g. aprilgrid:6x6:0.088:0.3 or checkerboard:9x6:0.025."),
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="rig-calibration file (.yaml).")],
    gyro: Annotated[
        str | None,
        typer.Option(
            help="A gyro CSV (ts,wx,wy,wz in ns, rad/s) for a detections CSV; for a recording "
            "the gyro's topic (/fog, /imu/raw or a sensor_msgs/msg/Imu topic; default the FOG)."
        ),
    ] = None,
    max_offset: Annotated[
        float,
        typer.Option(
            help="Search the time offset over ± this many seconds.",
            callback=positive_finite("seconds", most=5.0),
        ),
    ] = 0.5,
    bootstrap: Annotated[
        int,
        typer.Option(help="Bootstrap resamples of the view pairs (0: none).", callback=_resamples),
    ] = 200,
) -> None:
    """Fit a gyro's rotation into the camera, its time offset and bias, from target views."""
    from lbds.dataset.calibration.camera_imu import calibrate_views_gyro
    from lbds.dataset.calibration.camera_imu_inputs import (
        csv_inputs,
        gyro_source_kind,
        recording_inputs,
    )
    from lbds.schemas.calibration import read_calibration_file
    from lbds.schemas.camera import Camera

    kind = gyro_source_kind(source, gyro)
    gyro_file = Path(gyro) if kind == "csv" and gyro is not None else None
    check_output(
        out, option="--out", suffixes=(".yaml", ".yml"), inputs=(source, camera, gyro_file)
    )
    camera_record = read_calibration_file(camera)
    cam = Camera.from_calibration(camera_record, source=str(camera))
    centre_sigma = _principal_point_sigma(camera_record)
    if kind == "csv":
        assert gyro_file is not None
        inputs = csv_inputs(source, gyro_file, target=target)
    else:
        with new_progress() as progress:
            inputs = recording_inputs(
                source, target=target, gyro_topic=gyro, progress=ProgressBars(progress)
            )
    found = calibrate_views_gyro(
        inputs.views,
        cam,
        inputs.gyro.t_s,
        inputs.gyro.omega,
        origin_ns=inputs.gyro.origin_ns,
        times_s=inputs.view_times_s,
        max_offset_s=max_offset,
        bootstrap=bootstrap,
        principal_point_sigma_px=centre_sigma,
    )
    result, poses = found.calibration, found.poses
    stream = inputs.gyro.stream
    record = rig_calibration_record(
        result, stream=stream, source=str(source), gyro_source=inputs.gyro.source
    )
    record["camera_imu_fit"]["views_dropped"] = {
        "few_points": poses.dropped_few_points,
        "reprojection": poses.dropped_rms,
        "no_frame_info": inputs.frames_without_info,
    }
    if found.rolling_shutter is not None:  # the joint solve of the views' rolling shutter
        record["camera_imu_fit"]["rolling_shutter_poses"] = {
            "reprojection_rms_px_before": found.rolling_shutter.rms_before,
            "reprojection_rms_px_after": found.rolling_shutter.rms_after,
            "iterations": found.rolling_shutter.iterations,
        }
    text = _HEADER.format(stream=stream) + yaml.safe_dump(
        record, sort_keys=False, default_flow_style=None, width=200
    )
    write_text(out, text, inputs=(source, camera, gyro_file))
    _print_table(record, stream=stream, title=f"{source.name} → {out}")
    for note in inputs.notes:
        console.print(f"note: {note}", markup=False, highlight=False)


def _print_table(record: dict[str, Any], *, stream: str, title: str) -> None:
    R = record[f"R_camera_{stream}"]
    sigma_r = record["rotation_sigma_deg"]
    bias, sigma_b = record["gyro_bias_rad_s"], record["gyro_bias_sigma_rad_s"]
    table = Table("quantity", "value", "± 1σ", title=title)
    for i, row in enumerate(R):
        table.add_row(
            f"R_camera_{stream}[{i}]" if i else f"R_camera_{stream}",
            "  ".join(f"{v:+.6f}" for v in row),
            f"{sigma_r[i]:.3f}° about {'xyz'[i]}",
        )
    table.add_row(
        "time_offset", f"{record['time_offset_s'] * 1e3:+.3f} ms",
        f"{record['time_offset_sigma_s'] * 1e3:.3f} ms",
    )  # fmt: skip
    table.add_row(
        "gyro_bias",
        "  ".join(f"{v:+.5f}" for v in bias) + " rad/s",
        "  ".join(f"{v:.5f}" for v in sigma_b),
    )
    angle = math.degrees(math.acos(max(-1.0, min(1.0, (sum(R[i][i] for i in range(3)) - 1) / 2))))
    table.add_row("rotation angle", f"{angle:.3f}°", "")
    table.add_row("residual rms", f"{record['residual_rms_rad_s']:.4f} rad/s", "")
    table.add_row(
        "views / pairs",
        f"{record['views_used']} / {record['pairs_used']} "
        f"({record['camera_imu_fit']['pairs_outliers']} outlier pairs)",
        "",
    )
    console.print(table)
