"""``lbds calibrate camera-imu``: each gyro's rotation, time offset and bias against the camera."""

from lbds.tools.cli.calibrate import calibrate_app

__all__ = ["calibrate_app"]
