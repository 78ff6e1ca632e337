"""The metadata records a virtual run's recording carries: ``lbds.rig`` and ``lbds.calibration``.

They hold what a rig owner states once: the devices (models, rates, the IMU's gain scales, the
mocap's rigid bodies) and the calibration (camera matrix, sensor-to-camera rotations, targets).
"""

from typing import Any

import numpy as np

from lbds.acquire.virtual_rig import scenes
from lbds.acquire.virtual_rig.frames import R_CAMERA_BODY, R_CAMERA_FOG, R_CAMERA_IMU
from lbds.acquire.virtual_rig.motion import CART_CONTROL_HZ
from lbds.acquire.virtual_rig.runs import VirtualRun
from lbds.acquire.virtual_rig.scenarios import RailScenario, RobotScenario, Scenario
from lbds.acquire.virtual_rig.sensors import (
    ENCODER_M_PER_COUNT,
    FogModel,
    Gx1Model,
    MocapModel,
    marker_layout,
)
from lbds.schemas import frame_spec
from lbds.schemas.devices import GX1_TICK_S
from lbds.schemas.recording.rig_devices import (
    CameraDescription,
    FogDescription,
    Gx1Description,
    MocapDescription,
    RailDescription,
)


def rig_record(run: VirtualRun) -> dict[str, Any]:
    s = run.scenario
    camera = s.camera
    devices: dict[str, Any] = {
        "camera": CameraDescription(
            backend="simulated",
            model="Point Grey Flea2 (virtual, GenICam view)",
            extra={
                "width": camera.width,
                "height": camera.height,
                "pixel_format": camera.pixel_format,
                "exposure_s": camera.exposure_s,
                "gain_db": camera.gain_db,
                "nominal_frame_rate_hz": camera.nominal_fps,
                "trigger_mode": "hardware" if camera.triggered else "free_run",
                "timestamp_tick_hz": camera.tick_hz,
            },
        ).to_json()
    }
    if isinstance(s, RobotScenario):
        fog, gx1, mocap = FogModel(), Gx1Model(), MocapModel(loss=s.mocap_loss)
        devices["fog"] = FogDescription(
            backend="simulated",
            model="Fizoptika VG941-3MD",
            port="virtual",
            baud=115200,
            rate_hz=fog.rate_hz,
            spec="fog_vg941_3md",
            frame_bytes=float(frame_spec("fog_vg941_3md")["length"]),
            extra={"angle_lsb_rad": fog.angle_lsb_rad},
        ).to_json()
        devices["imu"] = Gx1Description(
            backend="simulated",
            model="MicroStrain 3DM-GX1",
            port="virtual",
            baud=115200,
            timer_tick_s=GX1_TICK_S,
            gain_scales={
                "gyro": gx1.gain_scale_gyro,
                "accel": gx1.gain_scale_accel,
                "mag": gx1.gain_scale_mag,
            },
            extra={
                "firmware": gx1.firmware,
                "serial_number": gx1.serial_number,
                "command": "0x01 raw sensor, continuous",
                "period_s": gx1.period_s,
            },
        ).to_json()
        devices["mocap"] = MocapDescription(
            backend="simulated",
            model="OptiTrack S250e, Motive",
            extra={
                "server": "virtual",
                "natnet_version": mocap.natnet_version,
                "rate_hz": mocap.rate_hz,
                "hires_clock_hz": mocap.hires_clock_hz,
                "rigid_bodies": [
                    {
                        "id": mocap.body_id,
                        "name": mocap.body_name,
                        "markers_body_m": marker_layout(np.random.default_rng(7)).round(5).tolist(),
                    }
                ],
            },
        ).to_json()
    else:
        devices["rail"] = RailDescription(
            backend="simulated",
            model="Quanser IP02 cart, Simulink speed controller",
            rate_hz=CART_CONTROL_HZ,
            extra={
                "encoder_m_per_count": ENCODER_M_PER_COUNT,
                "trigger_spacing_m": s.trigger_spacing_m,
            },
        ).to_json()
    return {"devices": devices}


def calibration_record(
    scenario: Scenario, scene: scenes.PlanarScene | None = None
) -> dict[str, Any]:
    """The lbds.calibration record: what a rig owner measures once (camera, mounting, targets).

    A rail set also states the target plate's distance (along the optical axis, at encoder
    position 0) and the cart's direction of travel in camera axes, which turn encoder travel into
    image motion (f · d / Z). A robot run, given its ``scene``, states the wall as the rig owner
    surveys it in the mocap world (markers on the board): ``target`` with the plane's texel-origin
    ``origin_w``, its unit axes ``axis_u_w``/``axis_v_w``, the pattern's corners ``corners_uv``
    (M, 2) in plane metres and ``period_m`` (w, h) when the pattern repeats (else null). The
    mocap rigid body's pivot is the camera's optical centre (set so in Motive).

    The record is what a rig file holds before any calibration: the thesis's pinhole camera
    (distortion-free, global shutter) and the drawn gyro mountings, whatever the rig's true lens,
    shutter and mounting (:func:`true_calibration`).
    """
    camera = scenario.camera
    record: dict[str, Any] = {
        "camera_matrix": camera.camera_matrix.tolist(),
        "distortion": [0.0, 0.0, 0.0, 0.0, 0.0],
        "lens_model": "pinhole",
        "line_delay_s": 0.0,
        "image_size": [camera.width, camera.height],
        "R_camera_fog": R_CAMERA_FOG.tolist(),
        "R_camera_imu": R_CAMERA_IMU.tolist(),
        "R_camera_body": R_CAMERA_BODY.tolist(),
    }
    if isinstance(scenario, RailScenario):
        record["target_distance_m"] = scenario.distance_m
        record["rail_direction_camera"] = [0.0, 0.0, 1.0] if scenario.zoom else [1.0, 0.0, 0.0]
    elif scene is not None:
        record["target"] = {
            "scene": scene.name,
            "origin_w": scene.origin_w.tolist(),
            "axis_u_w": scene.axis_u_w.tolist(),
            "axis_v_w": scene.axis_v_w.tolist(),
            "corners_uv": np.round(scene.corners_uv, 7).tolist(),
            "period_m": list(scene.size_m) if scene.tile else None,
        }
    return record


def true_calibration(run: VirtualRun) -> dict[str, Any]:
    """What a perfect calibration of the run's rig would find: :func:`calibration_record` with
    the true camera (``Camera.to_calibration``: lens, distortion, line delay) and the true
    ``R_camera_fog``/``R_camera_imu``. Equal to the recorded record on the default rig."""
    record = calibration_record(run.scenario, run.scene)
    camera = run.scenario.camera
    if camera.lens != "pinhole" or camera.readout_s > 0.0:
        record |= camera.true_camera().to_calibration()
    if run.scenario.rig.mounting_error_deg > 0.0:
        record["R_camera_fog"] = run.R_camera_fog.tolist()
        record["R_camera_imu"] = run.R_camera_imu.tolist()
    return record
