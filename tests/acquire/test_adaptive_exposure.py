"""The recorder's side of the adaptive exposure: gyro samples in, the camera's setter called."""

import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from lbds.acquire import messages
from lbds.acquire.adaptive_exposure import (
    AdaptiveExposure,
    controllable_camera,
    gyro_rotations,
    limits_of,
)
from lbds.acquire.device import Device, Sample, create
from lbds.acquire.recorder import Recorder
from lbds.acquire.rig import Rig, save_rig
from lbds.schemas import topics
from lbds.schemas.errors import ConfigError

F = 1000.0
#: The FOG mounted turned 90° about the camera's z: its x axis is the camera's y.
R_CAMERA_FOG = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
CALIBRATION = {
    "camera_matrix": [[F, 0, 500], [0, F, 400], [0, 0, 1]],
    "distortion": [],
    "lens_model": "pinhole",
    "R_camera_fog": R_CAMERA_FOG,
    "R_camera_imu": np.eye(3).tolist(),
}
DESCRIPTION = {
    "exposure_s": 0.030,
    "gain_db": 0.0,
    "exposure_range_s": [1e-4, 0.06],
    "gain_range_db": [0.0, 12.0],
    "width": 1001,
    "height": 801,
    "nominal_frame_rate_hz": 15.0,
}
CORNER = math.hypot(1.25, 0.2)  # a pan's speed at the image corner over f ω (pinhole)


class FakeCamera(Device):
    backend = "fake_camera"

    def __init__(self) -> None:
        super().__init__("camera", {})
        self.calls: list[tuple[float, float | None]] = []

    def open(self) -> None: ...

    def read(self, timeout_s: float) -> list[Sample]:
        return []

    def close(self) -> None: ...

    def set_exposure(
        self, exposure_s: float, *, gain_db: float | None = None
    ) -> tuple[float, float | None]:
        self.calls.append((exposure_s, gain_db))
        return round(exposure_s, 5), gain_db  # the camera's 10 µs steps


class FakeGyro(Device):
    def __init__(self, backend: str) -> None:
        super().__init__(backend, {})
        self.backend = backend  # type: ignore[misc]

    def open(self) -> None: ...

    def read(self, timeout_s: float) -> list[Sample]:
        return []

    def close(self) -> None: ...


def _fog(counter: int, host_ns: int, angle: list[float]) -> Sample:
    message = messages.fog_sample(
        host_ns=host_ns, counter=counter % 65536, counter_unwrapped=counter,
        angle_counts=[0, 0, 0], angle_rad=angle,
    )  # fmt: skip
    return Sample(topics.FOG, message, host_ns, host_ns, counter)


def _controller(camera: FakeCamera, **options: Any) -> AdaptiveExposure:
    devices = {"camera": camera, "fog": FakeGyro("fog_vg941"), "imu": FakeGyro("gx1")}
    return AdaptiveExposure(
        camera,
        max_blur_px=10.0,
        calibration=CALIBRATION,
        rotations=gyro_rotations(CALIBRATION, devices),
        describe=lambda: DESCRIPTION,
        **options,
    )


def _turn(control: AdaptiveExposure, rate_rad_s: float, *, seconds: float, t0_ns: int) -> int:
    """Feed the FOG turning about its x axis at ``rate_rad_s``; returns the last host time."""
    host = t0_ns
    for k in range(int(seconds * 600)):
        host = t0_ns + round(k / 600 * 1e9)
        control.observe(_fog(k, host, [rate_rad_s * k / 600, 0.0, 0.0]))
    return host


def test_the_fog_s_rate_turned_into_camera_axes_sets_the_exposure_and_gain() -> None:
    camera = FakeCamera()
    control = _controller(camera)
    now = _turn(control, 0.8, seconds=0.5, t0_ns=10**18)
    setting = control.step(now)
    assert setting is not None
    # FOG x = camera y (a pan): 0.8 rad/s moves the corner f · 0.8 · 1.2659 px/s
    assert setting.speed_px_s == pytest.approx(F * 0.8 * CORNER, rel=1e-3)
    expected = 0.8 * 10.0 / (F * 0.8 * CORNER)
    assert camera.calls == [(pytest.approx(expected, rel=1e-3), pytest.approx(
        20 * math.log10(0.030 / expected), rel=1e-3))]  # fmt: skip
    assert control.applied[0][2] == round(expected, 5)


def test_small_changes_wait_for_the_refresh_and_a_calm_rig_returns_to_nominal() -> None:
    camera = FakeCamera()
    control = _controller(camera, refresh_s=1.0)
    t0 = 10**18
    now = _turn(control, 0.8, seconds=0.5, t0_ns=t0)
    control.step(now)
    now = _turn(control, 0.81, seconds=0.5, t0_ns=now + 1_000_000)  # 1 % faster: in the deadband
    control.step(now)
    assert len(camera.calls) == 1
    control.step(now + 1_100_000_000)  # no samples in the window: nothing to say
    assert len(camera.calls) == 1
    now = _turn(control, 0.81, seconds=1.2, t0_ns=now + 1_000_000)
    control.step(now)  # more than refresh_s since the last send: sent again
    assert len(camera.calls) == 2
    now = _turn(control, 0.0, seconds=0.5, t0_ns=now + 1_000_000)
    control.step(now)
    assert camera.calls[-1] == (0.030, 0.0)


def test_without_fog_samples_the_imu_s_rates_are_used() -> None:
    camera = FakeCamera()
    control = _controller(camera)
    t0 = 10**18
    for k in range(100):
        message = messages.gx1_raw_sample(
            host_ns=t0 + k * 3_000_000, timer_ticks=k, timer_ticks_unwrapped=k,
            mag_counts=[0] * 3, accel_counts=[0] * 3, gyro_counts=[0] * 3,
            magnetic_field_gauss=[0.0] * 3, acceleration_g=[0.0] * 3,
            angular_velocity_rad_s=[0.0, 0.0, 2.0],  # a roll: the corners move r · ω
        )  # fmt: skip
        control.observe(Sample(topics.IMU, message, t0 + k * 3_000_000, 0, k))
    setting = control.step(t0 + 99 * 3_000_000)
    assert setting is not None
    assert setting.speed_px_s == pytest.approx(2.0 * math.hypot(500, 400), rel=1e-3)


def test_before_the_camera_opens_nothing_is_set() -> None:
    camera = FakeCamera()
    control = AdaptiveExposure(
        camera, max_blur_px=10.0, calibration=CALIBRATION,
        rotations={topics.FOG.name: np.eye(3)}, describe=lambda: {"backend": "x"},
    )  # fmt: skip
    now = _turn(control, 0.8, seconds=0.5, t0_ns=10**18)
    assert control.step(now) is None and camera.calls == []
    assert limits_of({"exposure_s": 0.03}) is None


def test_a_rig_that_cannot_adapt_is_refused_in_one_line(tmp_path: Path) -> None:
    fog = FakeGyro("fog_vg941")
    with pytest.raises(ConfigError, match="no camera whose exposure lbds sets"):
        controllable_camera({"fog": fog})
    with pytest.raises(ConfigError, match="several"):
        controllable_camera({"a": FakeCamera(), "b": FakeCamera()})
    with pytest.raises(ConfigError, match="needs a gyro"):
        gyro_rotations({"camera_matrix": CALIBRATION["camera_matrix"]}, {"fog": fog})
    with pytest.raises(ConfigError, match="no camera_matrix"):
        gyro_rotations({"R_camera_fog": R_CAMERA_FOG}, {"fog": fog})
    rig = Rig("no camera", {"fog": {"backend": "fog_vg941", "port": "/dev/null"}}, CALIBRATION)
    with pytest.raises(ConfigError, match="adaptive_exposure: the rig has no camera") as refused:
        Recorder(rig, tmp_path / "run.mcap", adaptive_exposure=10.0)
    assert refused.value.parameter == "adaptive_exposure"  # the CLI names its option for it
    with pytest.raises(ConfigError, match="cannot set an exposure"):
        create("fog", {"backend": "fog_vg941", "port": "/dev/null"}).set_exposure(0.01)


LBDS = str(Path(sys.executable).with_name("lbds"))


def _one_line_error(*args: str) -> str:
    result = subprocess.run([LBDS, *args], capture_output=True, text=True, timeout=60)
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 1, result.stderr[-2000:]
    assert len(lines) == 1 and lines[0].startswith("lbds: error: "), result.stderr[-2000:]
    return lines[0]


def test_lbds_record_refuses_a_rig_it_cannot_adapt_before_recording(tmp_path: Path) -> None:
    rig = tmp_path / "rig.yaml"
    devices = {
        "fog": {"backend": "fog_vg941", "port": str(tmp_path / "no-pty")},
        "camera": {"backend": "virtual_camera", "port": 9},
    }
    save_rig(Rig("uncalibrated", devices), rig)
    out = tmp_path / "run.mcap"
    line = _one_line_error(
        "record", "--rig", str(rig), "--out", str(out), "--adaptive-exposure", "10"
    )
    assert "no camera_matrix" in line and not out.exists()
    line = _one_line_error(
        "record", "--rig", str(rig), "--out", str(out), "--adaptive-exposure", "0"
    )
    assert "--adaptive-exposure" in line and "positive" in line
