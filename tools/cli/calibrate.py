"""``lbds calibrate``: the camera's intrinsics and lens, and each gyro against the camera."""

import math
import time
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, cast

import numpy as np
import typer
import yaml
from rich.table import Table

from lbds.schemas.errors import ConfigError, InputError
from lbds.schemas.outputs import write_text
from lbds.tools.cli.app import ProgressBars, app, console, new_progress
from lbds.tools.cli.options import OUT, check_output, options_named

if TYPE_CHECKING:
    from lbds.dataset.calibration.detections import Detections
    from lbds.dataset.calibration.intrinsics import IntrinsicsResult, ViewError
    from lbds.dataset.calibration.targets import TargetSpec
    from lbds.schemas.camera import LensModel

calibrate_app = typer.Typer(
    help="Calibrate a rig: the camera's intrinsics, then each gyro against the camera.",
    no_args_is_help=True,
)
app.add_typer(calibrate_app, name="calibrate")


def _lens(value: str) -> str:
    lens = value.lower()
    if lens not in ("radtan", "fisheye", "pinhole"):
        raise typer.BadParameter(f"{value!r} is not one of radtan, fisheye, pinhole")
    return lens


def _line_delay(value: float) -> float:
    if not (math.isfinite(value) and 0.0 <= value < 1.0):
        raise typer.BadParameter(f"{value} is not a row delay in seconds (0 ≤ S < 1)")
    return value


def _max_views(value: int) -> int:
    from lbds.dataset.calibration.intrinsics import MAX_VIEWS, MIN_VIEWS

    if value < MIN_VIEWS:
        raise typer.BadParameter(
            f"{value}: give {MIN_VIEWS} or more (a calibration needs 10 views)"
        )
    if value > MAX_VIEWS:
        raise typer.BadParameter(
            f"{value}: give at most {MAX_VIEWS} (one solve's time and memory grow with the square "
            "of its views; 60 spread views pin a camera down)"
        )
    return value


def _image_size(text: str | None) -> tuple[int, int] | None:
    if text is None:
        return None
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError as err:
        raise ConfigError(
            f"--image-size {text!r}: give WIDTHxHEIGHT in pixels, e.g. 752x480"
        ) from err
    if not (1 <= width <= 100_000 and 1 <= height <= 100_000):
        raise ConfigError(f"--image-size {text!r}: give 1 to 100000 pixels each way")
    return width, height


def _read_views(
    source: Path, target: "TargetSpec", bars: "ProgressBars"
) -> tuple["Detections", str]:
    """The source's views and what kind of source it is (``csv``, ``images``, ``recording``)."""
    from lbds.dataset.calibration.detections import (
        read_detections_csv,
        read_image_folder,
        read_recording_views,
    )
    from lbds.dataset.calibration.targets import check_object_points

    forms = "a detections CSV (.csv, .csv.gz), a folder of images or a recording (.mcap)"
    if not source.exists():
        raise InputError(f"{source}: no such file or folder; give {forms}")
    if source.is_dir():
        return read_image_folder(source, target, progress=bars), "images"
    name = source.name.lower()
    if name.endswith((".csv", ".csv.gz")):
        detections = read_detections_csv(source)
        ids = np.concatenate([v.ids for v in detections.views])
        points = np.concatenate([v.object_points for v in detections.views])
        try:
            deviation = check_object_points(target, ids, points)
        except InputError as err:
            raise InputError(
                f"{source}: its corners are not all on --target {target.spec} ({err})"
            ) from err
        if deviation > 1e-4:
            raise InputError(
                f"{source}: its target points differ from --target {target.spec}'s by up to "
                f"{deviation:.4f} m; give the target the detections were made with"
            )
        return detections, "csv"
    if name.endswith(".mcap"):
        return read_recording_views(source, target, progress=bars), "recording"
    raise InputError(f"{source}: not a source lbds calibrates from; give {forms}")


@calibrate_app.command("camera")
@options_named(
    {**OUT, "target": "--target"},
    {"target": " (--target SPEC)", "image_size": " with --image-size WxH"},
)
def camera_command(
    source: Annotated[
        Path,
        typer.Argument(help="Detections CSV (.csv, .csv.gz), a folder of images or a recording."),
    ],
    target: Annotated[
        str,
        typer.Option(
            help="The target: checkerboard:COLSxROWS:SQUARE_M, "
            "charuco:COLSxROWS:SQUARE_M:MARKER_M[:DICT] or aprilgrid:ROWSxCOLS:TAG_M:SPACING."
        ),
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="The camera calibration (.yaml).")],
    lens: Annotated[
        str,
        typer.Option(help="Lens model: radtan (k1 k2 p1 p2), fisheye, pinhole.", callback=_lens),
    ] = "radtan",
    image_size: Annotated[
        str | None,
        typer.Option(help="WIDTHxHEIGHT (a CSV source only; else inferred from the corners)."),
    ] = None,
    line_delay: Annotated[
        float,
        typer.Option(
            help="Rolling-shutter row delay, s (datasheet; stored, not measured). 0: global.",
            callback=_line_delay,
        ),
    ] = 0.0,
    max_views: Annotated[
        int, typer.Option(help="Most views to solve with (spread out).", callback=_max_views)
    ] = 60,
    coverage: Annotated[
        Path | None,
        typer.Option(help="Where the corners were in the image (default OUT.coverage.png)."),
    ] = None,
) -> None:
    """Calibrate the camera's intrinsics and lens from views of a planar target."""
    from lbds.dataset.calibration.intrinsics import calibrate_intrinsics
    from lbds.dataset.calibration.targets import parse_target
    from lbds.tools.calibration_plots import coverage_plot

    spec = parse_target(target)
    check_output(out, option="--out", suffixes=(".yaml", ".yml"), inputs=(source,))
    coverage = coverage or out.with_name(f"{out.stem}.coverage.png")
    check_output(
        coverage, option="--coverage", suffixes=(".png", ".svg", ".pdf"), inputs=(source, out)
    )
    size = _image_size(image_size)
    start = time.perf_counter()
    with new_progress() as progress:
        bars = ProgressBars(progress)
        detections, kind = _read_views(source, spec, bars)
        if detections.image_size is not None:
            if size is not None and size != detections.image_size:
                raise ConfigError(
                    f"--image-size {image_size}: the images are "
                    f"{detections.image_size[0]}x{detections.image_size[1]}; leave it out"
                )
            size = detections.image_size
        notes = list(detections.notes)
        if size is not None and detections.views:
            top = np.max([np.max(v.image_points, axis=0) for v in detections.views], axis=0)
            if top[0] > size[0] - 0.5 or top[1] > size[1] - 0.5:
                raise ConfigError(
                    f"--image-size {image_size}: corners reach ({top[0]:.0f}, {top[1]:.0f}) px, "
                    "outside the image; give the camera's full image size"
                )
        if size is None:
            from lbds.dataset.calibration.intrinsics import infer_image_size

            size = infer_image_size(detections.views)
            notes.append(
                f"image size {size[0]}x{size[1]} inferred from the corners' extent; give "
                "--image-size WxH for the camera's true size"
            )
        result = calibrate_intrinsics(
            detections.views,
            image_size=size,
            lens_model=cast("LensModel", lens),
            max_views=max_views,
            line_delay_s=line_delay,
            progress=bars,
        )
    notes += result.notes
    document = _document(result, target=spec.spec, source=source, kind=kind, notes=notes)
    header = f"# lbds calibrate camera {source.name} --target {spec.spec} --lens {lens}\n"
    write_text(
        out,
        header + yaml.safe_dump(document, sort_keys=False, width=100, allow_unicode=True),
        inputs=(source,),
    )
    coverage_plot(
        result.image_points, size, coverage, title=f"{source.name}: corners used ({spec.spec})"
    )
    _print_result(result, len(detections.views))
    for note in notes:
        console.print(f"note: {note}", markup=False, highlight=False)
    console.print(f"{out}, {coverage} in {time.perf_counter() - start:.1f} s", highlight=False)


def _document(
    result: "IntrinsicsResult", *, target: str, source: Path, kind: str, notes: list[str]
) -> dict[str, Any]:
    """The camera.yaml fields: the calibration record's camera fields, then the figures."""

    def row(error: "ViewError") -> dict[str, Any]:
        item: dict[str, Any] = {"view": error.view, "t_ns": error.t_ns}
        if error.frame_id >= 0:
            item["frame_id"] = error.frame_id
        return item | {"corners": error.corners, "rms_px": round(error.rms_px, 4)}

    return result.camera.to_calibration() | {
        "rms_px": result.rms_px,
        "views_used": len(result.per_view),
        "corners_used": result.corners_used,
        "views_usable": result.views_usable,
        "intrinsics_sigma": result.sigma,
        "intrinsics_sigma_method": result.sigma_method,
        "intrinsics_sigma_jacobian": result.sigma_jacobian,
        "target_normal_spread_deg": round(result.normal_spread_deg, 2),
        "calibration_target": target,  # not "target": the record's scene plane placement
        "source": str(source),
        "source_kind": kind,
        "notes": notes,
        "per_view_rms_px": [row(e) for e in result.per_view],
        "dropped_views": [row(e) for e in result.dropped],
    }


def _print_result(result: "IntrinsicsResult", views_seen: int) -> None:
    camera = result.camera
    K = camera.camera_matrix  # noqa: N806
    s = result.sigma
    console.print(
        f"{camera.lens_model} camera from {len(result.per_view)} views ({views_seen} seen, "
        f"{result.views_usable} usable, {len(result.dropped)} dropped), "
        f"{result.corners_used} corners: RMS [bold]{result.rms_px:.3f} px[/bold]"
    )
    worst = sorted(result.per_view, key=lambda e: -e.rms_px)[:5]
    table = Table("view", "corners", "RMS (px)", title="worst views")
    for error in worst:
        table.add_row(error.view, str(error.corners), f"{error.rms_px:.3f}")
    console.print(table)
    console.print(
        f"fx {K[0, 0]:.3f} ± {s['fx']:.3f}  fy {K[1, 1]:.3f} ± {s['fy']:.3f}  "
        f"cx {K[0, 2]:.3f} ± {s['cx']:.3f}  cy {K[1, 2]:.3f} ± {s['cy']:.3f} px "
        f"(σ: {result.sigma_method})",
        highlight=False,
    )
    if camera.distortion.size:
        values = " ".join(f"{d:.6g}" for d in camera.distortion)
        console.print(f"distortion ({camera.lens_model}): {values}", highlight=False)
    if camera.line_delay_s > 0:
        console.print(f"line delay {camera.line_delay_s:g} s/row (given, not measured)")
