"""``lbds calibrate``: the camera's intrinsics and lens, and each gyro against the camera."""

import typer

from lbds.tools.cli.app import app

calibrate_app = typer.Typer(
    help="Calibrate a rig: the camera's intrinsics, then each gyro against the camera.",
    no_args_is_help=True,
)
app.add_typer(calibrate_app, name="calibrate")
