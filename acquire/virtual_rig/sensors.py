"""The motion sensors of the virtual rig (thesis Table 4.2), sampled from the true motion.

Pure numpy: each function takes the motion, a clock, a latency model and a random generator and
returns the samples as arrays, exactly as the device would put them on the wire (counters, ticks,
raw counts) plus the host receive time. Turning them into messages is the writer's job.
"""

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from lbds.acquire.virtual_rig.clocks import Latency
from lbds.acquire.virtual_rig.frames import R_CAMERA_BODY, R_CAMERA_FOG, R_CAMERA_IMU
from lbds.acquire.virtual_rig.motion import Motion, acceleration, angular_velocity
from lbds.schemas import frame_spec
from lbds.schemas.arrays import FloatArray, IntArray
from lbds.schemas.clock import ClockMap
from lbds.schemas.devices import GX1_TICK_S, gx1_counts_per_unit

GRAVITY_W = np.array([0.0, -9.80665, 0.0])  # OptiTrack world, y up
EARTH_FIELD_W_GAUSS = np.array([0.05, -0.40, -0.24])
G = 9.80665


@dataclass
class SensorSamples:
    """Samples of one stream: host receive times, device times, and the wire fields.

    Attributes:
        host_s: (N,) host receive time, seconds from the run's origin.
        device_s: (N,) device time of each sample as recorded (the native stamp, unwrapped as
            the recorder unwraps it from its first value, × the nominal period), seconds.
        clock: the true map of ``device_s`` onto host time (for the truth file).
        fields: per-sample arrays named as in the stream's message.
        truth: what the truth file records of the sensor itself (a gyro's ``gyro_bias_rad_s``
            about its own axes).
    """

    host_s: FloatArray
    device_s: FloatArray
    clock: ClockMap
    fields: dict[str, NDArray[np.generic]] = field(default_factory=dict)
    truth: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.host_s.shape[0])


def _sample_times(clock: ClockMap, rate_hz: float, t_end_s: float, first_index: int) -> IntArray:
    """Indices k ≥ first_index of device ticks k / rate_hz that fall inside host [0, t_end]."""
    k0 = int(np.ceil(clock.device_time(np.array([0.0]))[0] * rate_hz))
    k1 = int(np.floor(clock.device_time(np.array([t_end_s]))[0] * rate_hz))
    return np.arange(max(k0, first_index), k1 + 1, dtype=np.int64)


def _integrated_rates(
    motion: Motion, t_s: FloatArray, r_sensor_camera: FloatArray, *, step_s: float
) -> FloatArray:
    """∫ω dt in sensor axes from t = 0 to each of ``t_s`` (N,), on a fine grid, (N, 3) rad."""
    grid = np.arange(0.0, float(t_s.max()) + 2 * step_s, step_s)
    w = angular_velocity(motion, grid) @ r_sensor_camera.T
    integral = np.concatenate([np.zeros((1, 3)), np.cumsum(0.5 * (w[1:] + w[:-1]) * step_s, 0)])
    return np.stack([np.interp(t_s, grid, integral[:, i]) for i in range(3)], axis=1)


# --- Fizoptika VG941-3MD fibre-optic gyro, 600 Hz integrated angles -----------------------------


@dataclass(frozen=True)
class FogModel:
    rate_hz: float = 600.0
    angle_lsb_rad: float = frame_spec("fog_vg941_3md")["fields"][1]["scale"]
    arw_rad_sqrt_s: float = np.deg2rad(0.02) / 60.0  # 0.02 °/√h angle random walk
    bias_sigma_rad_s: float = np.deg2rad(1.0) / 3600.0  # 1 °/h
    range_rad_s: float = np.deg2rad(500.0)


def simulate_fog(
    motion: Motion,
    clock: ClockMap,
    latency: Latency,
    rng: np.random.Generator,
    *,
    model: FogModel = FogModel(),
    r_camera_fog: FloatArray = R_CAMERA_FOG,
) -> SensorSamples:
    """FOG frames: the integrated rotation about its x, y, z axes since power-up of the stream.

    Args:
        r_camera_fog: (3, 3) the FOG's true mounting (FOG axes → camera axes).
    """
    k = _sample_times(clock, model.rate_hz, motion.duration_s, 0)
    t = clock.host_time(k / model.rate_hz)
    angles = _integrated_rates(motion, t, np.asarray(r_camera_fog).T, step_s=1 / 6000)
    dt = 1.0 / model.rate_hz
    walk = np.cumsum(rng.normal(0.0, model.arw_rad_sqrt_s * np.sqrt(dt), (k.size, 3)), axis=0)
    bias = rng.normal(0.0, model.bias_sigma_rad_s, 3)
    angles = angles + walk + bias * t[:, None]
    counts = np.round(angles / model.angle_lsb_rad).astype(np.int64)
    unwrapped = k - k[0] + (k[0] & 0xFFFF)
    return SensorSamples(
        host_s=latency.receive_times(rng, t),
        device_s=unwrapped / model.rate_hz,
        clock=clock.shifted((k[0] - unwrapped[0]) / model.rate_hz),
        fields={
            "counter": k & 0xFFFF,
            "counter_unwrapped": unwrapped,
            "angle_counts": counts,
            "angle_rad": counts * model.angle_lsb_rad,
        },
        truth={"gyro_bias_rad_s": bias.tolist()},
    )


# --- MicroStrain 3DM-GX1, raw sensor replies at 333 Hz ------------------------------------------


@dataclass(frozen=True)
class Gx1Model:
    """The 3DM-GX1 as the rig uses it: raw-sensor continuous mode, filtering off (§4.4)."""

    period_s: float = 0.003  # 333 Hz
    gain_scale_gyro: int = 8500  # EEPROM 130: ±8.5 rad/s full scale of the int16 words
    gain_scale_accel: int = 7000  # EEPROM 230: ±7 g
    gain_scale_mag: int = 2000  # EEPROM 232: ±2 gauss
    gyro_range_rad_s: float = np.deg2rad(300.0)
    accel_range_g: float = 5.0
    gyro_noise_rad_s: float = np.deg2rad(0.5)
    gyro_bias_sigma_rad_s: float = np.deg2rad(0.3)
    accel_noise_g: float = 0.004
    accel_bias_sigma_g: float = 0.01
    mag_noise_gauss: float = 0.003
    firmware: str = "3.1.03"
    serial_number: int = 2310


def simulate_gx1(
    motion: Motion,
    clock: ClockMap,
    latency: Latency,
    rng: np.random.Generator,
    *,
    model: Gx1Model = Gx1Model(),
    r_camera_imu: FloatArray = R_CAMERA_IMU,
) -> SensorSamples:
    """Raw gyro, accelerometer and magnetometer words with the 16-bit timer ticks.

    Args:
        r_camera_imu: (3, 3) the IMU's true mounting (IMU axes → camera axes).
    """
    r_camera_imu = np.asarray(r_camera_imu, dtype=np.float64)
    k = _sample_times(clock, 1.0 / model.period_s, motion.duration_s, 0)
    continuous_s = k * model.period_s
    t = clock.host_time(continuous_s)
    ticks = np.floor(continuous_s / GX1_TICK_S).astype(np.int64)
    _, r_wc = motion.pose(t)
    r_imu_world = r_camera_imu.T @ np.swapaxes(r_wc, 1, 2)  # world → camera → IMU
    gyro = angular_velocity(motion, t) @ r_camera_imu  # (ω_c)ᵀ R = (Rᵀ ω_c)ᵀ
    gyro_bias = rng.normal(0.0, model.gyro_bias_sigma_rad_s, 3)
    gyro += gyro_bias
    gyro += rng.normal(0.0, model.gyro_noise_rad_s, gyro.shape)
    specific_force = acceleration(motion, t) - GRAVITY_W
    accel = np.einsum("nij,nj->ni", r_imu_world, specific_force) / G
    accel += rng.normal(0.0, model.accel_bias_sigma_g, 3)
    accel += rng.normal(0.0, model.accel_noise_g, accel.shape)
    mag = np.einsum("nij,j->ni", r_imu_world, EARTH_FIELD_W_GAUSS)
    mag += rng.normal(0.0, model.mag_noise_gauss, mag.shape)

    def quantise(values: FloatArray, scale: int, full_range: float) -> NDArray[np.int64]:
        """Counts of the int16 words; the sensor saturates at its measuring range."""
        limit = min(np.floor(full_range * gx1_counts_per_unit(scale)), 32767)
        return np.clip(np.round(values * gx1_counts_per_unit(scale)), -limit, limit).astype(
            np.int64
        )

    gyro_c = quantise(gyro, model.gain_scale_gyro, model.gyro_range_rad_s)
    accel_c = quantise(accel, model.gain_scale_accel, model.accel_range_g)
    mag_c = quantise(mag, model.gain_scale_mag, np.inf)
    unwrapped = ticks - ticks[0] + (ticks[0] & 0xFFFF)
    return SensorSamples(
        host_s=latency.receive_times(rng, t),
        device_s=unwrapped * GX1_TICK_S,
        clock=clock.shifted(float(ticks[0] - unwrapped[0]) * GX1_TICK_S),
        fields={
            "timer_ticks": ticks & 0xFFFF,
            "timer_ticks_unwrapped": unwrapped,
            "gyro_counts": gyro_c,
            "accel_counts": accel_c,
            "mag_counts": mag_c,
            "angular_velocity_rad_s": gyro_c / gx1_counts_per_unit(model.gain_scale_gyro),
            "acceleration_g": accel_c / gx1_counts_per_unit(model.gain_scale_accel),
            "magnetic_field_gauss": mag_c / gx1_counts_per_unit(model.gain_scale_mag),
        },
        truth={"gyro_bias_rad_s": gyro_bias.tolist()},
    )


# --- OptiTrack Motive over NatNet, rigid-body pose at 120 Hz -------------------------------------


@dataclass(frozen=True)
class MocapModel:
    rate_hz: float = 120.0
    hires_clock_hz: int = 3_312_787  # Motive 2.1's high-resolution clock (fixtures/natnet-3.0)
    loss: float = 0.10  # fraction of frames the capture PC lost (§4.4: below 10 % at 120 Hz)
    mean_loss_burst: float = 2.5  # frames
    wrong_pose_probability: float = 0.004  # marker swaps: poses contradicting the gyro (§4.4)
    position_noise_m: float = 0.0003
    orientation_noise_rad: float = np.deg2rad(0.08)
    processing_s: float = 0.0039  # mid-exposure → data received
    transmit_s: float = 0.0009  # data received → transmit
    body_id: int = 1
    body_name: str = "SensoRHex"
    natnet_version: str = "3.0.0.0"


def marker_layout(rng: np.random.Generator, n: int = 11) -> FloatArray:
    """Positions (n, 3) of the body's reflective markers in rigid-body axes, asymmetric (§4.4)."""
    return rng.uniform([-0.12, 0.0, -0.15], [0.12, 0.08, 0.10], (n, 3))


def burst_losses(
    rng: np.random.Generator, n: int, loss: float, mean_burst: float
) -> NDArray[np.bool_]:
    """A two-state (Gilbert) loss process with the given loss fraction and mean burst length."""
    if loss <= 0:
        return np.zeros(n, dtype=bool)
    leave_bad = 1.0 / mean_burst
    enter_bad = loss * leave_bad / (1.0 - loss)
    lost = np.zeros(n, dtype=bool)
    state = rng.random() < loss
    draws = rng.random(n)
    for i in range(n):
        lost[i] = state
        state = draws[i] >= leave_bad if state else draws[i] < enter_bad
    return lost


def simulate_mocap(
    motion: Motion,
    clock: ClockMap,
    latency: Latency,
    rng: np.random.Generator,
    *,
    model: MocapModel = MocapModel(),
) -> tuple[SensorSamples, dict[str, object]]:
    """NatNet frames of one rigid body (and its markers), with losses and wrong poses.

    The clock is Motive's high-resolution clock; device time is the camera mid-exposure stamp.

    Returns:
        The received frames and what was lost or corrupted on purpose (for the truth file).
    """
    k = _sample_times(clock, model.rate_hz, motion.duration_s, 0)
    mid_s = k / model.rate_hz
    t = clock.host_time(mid_s)
    p_wc, r_wc = motion.pose(t)
    r_wb = (
        r_wc @ R_CAMERA_BODY
    )  # body axes in world = R_wc R_cb, R_cb = R_CAMERA_BODY (its own inverse)
    rot = Rotation.from_matrix(r_wb) * Rotation.from_rotvec(
        rng.normal(0.0, model.orientation_noise_rad, (k.size, 3))
    )
    wrong = rng.random(k.size) < model.wrong_pose_probability
    if wrong.any():
        axis = rng.normal(size=(int(wrong.sum()), 3))
        axis /= np.linalg.norm(axis, axis=1, keepdims=True)
        angle = np.deg2rad(rng.uniform(3.0, 12.0, int(wrong.sum())))
        glitch = Rotation.identity(k.size).as_rotvec()
        glitch[wrong] = axis * angle[:, None]
        rot = rot * Rotation.from_rotvec(glitch)
    position = p_wc + rng.normal(0.0, model.position_noise_m, p_wc.shape)
    markers_b = marker_layout(np.random.default_rng(7))
    markers_w = np.einsum("nij,mj->nmi", rot.as_matrix(), markers_b) + position[:, None, :]
    markers_w += rng.normal(0.0, model.position_noise_m, markers_w.shape)

    received_ticks = np.round((mid_s + model.processing_s) * model.hires_clock_hz)
    transmit_ticks = received_ticks + np.round(
        (model.transmit_s + rng.exponential(0.0002, k.size)) * model.hires_clock_hz
    )
    transmit_host = clock.host_time(transmit_ticks / model.hires_clock_hz)
    lost = burst_losses(rng, k.size, model.loss, model.mean_loss_burst)
    keep = ~lost
    frame_number = k + 100_000
    samples = SensorSamples(
        host_s=latency.receive_times(rng, transmit_host[keep]),
        device_s=mid_s[keep],
        clock=clock,
        fields={
            "frame_number": frame_number[keep],
            "timestamp_s": (frame_number / model.rate_hz)[keep],
            "stamp_camera_mid_exposure": np.round(mid_s * model.hires_clock_hz).astype(np.int64)[
                keep
            ],
            "stamp_data_received": received_ticks.astype(np.int64)[keep],
            "stamp_transmit": transmit_ticks.astype(np.int64)[keep],
            "position": position[keep],
            "orientation_xyzw": rot.as_quat()[keep],
            "markers": markers_w[keep],
            "wrong_pose": wrong[keep],
        },
    )
    truth = {
        "frames_sent": int(k.size),
        "frames_dropped": int(lost.sum()),
        "wrong_pose_frame_numbers": [int(f) for f in frame_number[wrong & keep]],
    }
    return samples, truth


# --- the rail's encoder and controller, 1 kHz -----------------------------------------------

ENCODER_M_PER_COUNT = 0.0229e-3  # Quanser IP02 cart encoder


def simulate_rail_encoder(
    ticks: IntArray,
    travel_m: FloatArray,
    setpoint_m_s: FloatArray,
    trigger_ticks: IntArray,
    clock: ClockMap,
    latency: Latency,
    rng: np.random.Generator,
    *,
    rate_hz: float,
) -> SensorSamples:
    """Encoder samples of the controller loop.

    Args:
        ticks: (N,) controller tick numbers (its sample counter; device time = tick / rate_hz).
        travel_m: (N,) cart travel at each tick.
        setpoint_m_s: (N,) the speed set-point at each tick.
        trigger_ticks: (K,) ticks at which a camera trigger was issued.
    """
    counts = np.round(travel_m / ENCODER_M_PER_COUNT).astype(np.int64)
    triggers = np.searchsorted(np.sort(trigger_ticks), ticks, side="right")
    device_s = ticks / rate_hz
    return SensorSamples(
        host_s=latency.receive_times(rng, clock.host_time(device_s)),
        device_s=device_s,
        clock=clock,
        fields={
            "sample_index": ticks,
            "counts": counts,
            "position_m": counts * ENCODER_M_PER_COUNT,
            "velocity_setpoint_m_s": setpoint_m_s,
            "trigger_count": triggers.astype(np.int64),
        },
    )
