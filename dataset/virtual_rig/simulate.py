"""``lbds simulate``: a recording of the virtual rig, and the ground truth beside it.

The recording is written exactly as the recorder writes a real one (same writer, same messages,
host receive times as ``log_time``), so no pipeline stage can tell it apart except by its run
record saying ``source: simulated``. The truth (``run.truth.json`` and ``run.truth.npz``) holds
what no real rig can give: each stream's true clock map, each frame's true exposure window and
blur, and the camera pose at 1 kHz. No pipeline stage may read it; tests and bench scripts do.
"""

import heapq
import json
import logging
import multiprocessing
import zlib
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from lbds.acquire import messages
from lbds.acquire.writer import RecordingWriter
from lbds.dataset.frames import R_CAMERA_BODY, R_CAMERA_FOG, R_CAMERA_IMU
from lbds.dataset.virtual_rig import imaging, scenes
from lbds.dataset.virtual_rig.camera import (
    Exposure,
    exposure_poses,
    free_running,
    triggered,
    true_blur_px,
)
from lbds.dataset.virtual_rig.clocks import DeviceClock, Latency, draw_clock
from lbds.dataset.virtual_rig.motion import (
    CART_CONTROL_HZ,
    Motion,
    RailCart,
    RailSegment,
    WalkingRobot,
)
from lbds.dataset.virtual_rig.scenarios import RailScenario, RobotScenario, Scenario
from lbds.dataset.virtual_rig.sensors import (
    ENCODER_M_PER_COUNT,
    GX1_TICK_S,
    FogModel,
    Gx1Model,
    MocapModel,
    SensorSamples,
    marker_layout,
    simulate_fog,
    simulate_gx1,
    simulate_mocap,
    simulate_rail_encoder,
)
from lbds.schemas import lbds_version, topics
from lbds.schemas.errors import ConfigError

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
Progress = Callable[[str, int, int], None]

#: Host wall-clock time of the run's origin: 2013-05-20 08:00 UTC plus one day per seed.
TIME_ORIGIN_NS = 1_369_036_800_000_000_000
TRUTH_POSE_HZ = 1000.0
REFERENCE_SPEED_M_S = 0.05  # the stop-and-go pass that takes the sharp references
RETURN_SPEED_M_S = -0.10
SETTLE_S = 0.3


def truth_paths(recording: Path) -> tuple[Path, Path]:
    """``run.truth.json`` and ``run.truth.npz`` beside ``run.mcap``."""
    stem = recording.with_suffix("")
    return stem.with_name(stem.name + ".truth.json"), stem.with_name(stem.name + ".truth.npz")


# --- the rig of one scenario ------------------------------------------------------------------


@dataclass
class VirtualRun:
    """Everything a scenario's run is made of, before it is written."""

    scenario: Scenario
    seed: int
    motion: Motion
    scene: scenes.PlanarScene
    exposures: list[Exposure]
    camera_clock: DeviceClock
    camera_host_s: FloatArray
    streams: dict[str, SensorSamples]
    truth_extra: dict[str, Any] = field(default_factory=dict)


def _rngs(seed: int, name: str) -> dict[str, np.random.Generator]:
    """Independent generators per part, so changing one part leaves the others' draws alone."""
    parts = ("motion", "clocks", "camera", "fog", "imu", "mocap", "rail", "render")
    seq = np.random.SeedSequence([seed, zlib.crc32(name.encode())])
    return {
        part: np.random.default_rng(child)
        for part, child in zip(parts, seq.spawn(len(parts)), strict=False)
    }


def _camera_host_times(
    scenario: Scenario, exposures: list[Exposure], rng: np.random.Generator
) -> FloatArray:
    ends = np.array([e.end_s for e in exposures])
    return Latency(min_s=scenario.camera.transfer_s, jitter_s=0.002).receive_times(rng, ends)


def build_robot_run(s: RobotScenario, seed: int) -> VirtualRun:
    """A SensoRHex run: the walking camera, its FOG, IMU and OptiTrack."""
    rng = _rngs(seed, s.name)
    motion = WalkingRobot(s.speed_m_s, s.duration_s, seed=int(rng["motion"].integers(2**31)))
    start_height = float(motion.start_w[1])
    wall = scenes.robot_wall_placement(
        s.speed_m_s * s.duration_s + s.final_distance_m, center_height_m=start_height
    )
    scene = scenes.make_scene(
        s.scene, **wall, width_m=2.0, texel_m=0.0005, tile=True, square_m=0.04, seed=seed
    )
    c = rng["clocks"]
    clocks = {
        "camera": draw_clock(c, device_time_at_origin_s=c.uniform(100, 5000), drift_ppm=30),
        "fog": draw_clock(c, device_time_at_origin_s=c.uniform(5, 500), drift_ppm=20),
        "imu": draw_clock(c, device_time_at_origin_s=c.uniform(5, 1500), drift_ppm=50),
        "mocap": draw_clock(c, device_time_at_origin_s=c.uniform(60, 3000), drift_ppm=10),
    }
    camera = s.camera
    exposures = free_running(
        camera, first_stamp_s=float(rng["camera"].uniform(0.05, 0.12)), until_s=s.duration_s
    )
    serial_poll_s = 0.001  # a USB serial adapter's latency timer
    fog = simulate_fog(
        motion,
        clocks["fog"],
        Latency(min_s=17 * 10 / 115200, jitter_s=0.0001, poll_s=serial_poll_s),
        rng["fog"],
    )
    imu = simulate_gx1(
        motion,
        clocks["imu"],
        Latency(min_s=23 * 10 / 115200, jitter_s=0.0001, poll_s=serial_poll_s),
        rng["imu"],
    )
    mocap, mocap_truth = simulate_mocap(
        motion,
        clocks["mocap"],
        Latency(min_s=0.00015, jitter_s=0.0002),
        rng["mocap"],
        model=MocapModel(loss=s.mocap_loss),
    )
    return VirtualRun(
        scenario=s,
        seed=seed,
        motion=motion,
        scene=scene,
        exposures=exposures,
        camera_clock=clocks["camera"],
        camera_host_s=_camera_host_times(s, exposures, rng["camera"]),
        streams={"fog": fog, "imu": imu, "mocap": mocap},
        truth_extra={"mocap": mocap_truth},
    )


def rail_programme(s: RailScenario) -> tuple[list[RailSegment], list[float], float]:
    """The controller's set-points for one rail set.

    Returns:
        The segments; the times at which the stop-and-go pass triggers its sharp references (the
        cart at rest at each trigger position); the start of the constant-speed pass.
    """
    exposure_span = s.camera.exposure_delay_s + s.camera.exposure_s + 0.15
    segments = [RailSegment(0.0, 0.5)]
    reference_times: list[float] = []
    t = 0.5
    for k in range(s.frames):
        step = s.run_up_m if k == 0 else s.trigger_spacing_m
        segments.append(RailSegment(REFERENCE_SPEED_M_S, step / REFERENCE_SPEED_M_S))
        t += step / REFERENCE_SPEED_M_S
        segments.append(RailSegment(0.0, SETTLE_S + exposure_span))
        reference_times.append(t + SETTLE_S)
        t += SETTLE_S + exposure_span
    last = s.run_up_m + (s.frames - 1) * s.trigger_spacing_m
    segments += [RailSegment(RETURN_SPEED_M_S, last / -RETURN_SPEED_M_S), RailSegment(0.0, 0.6)]
    t += last / -RETURN_SPEED_M_S + 0.6
    pass_start = t
    travel = last + s.camera.exposure_s * s.speed_m_s + 0.01
    segments += [RailSegment(s.speed_m_s, travel / s.speed_m_s), RailSegment(0.0, 0.5)]
    return segments, reference_times, pass_start


def build_rail_run(s: RailScenario, seed: int) -> VirtualRun:
    """A rail set: stop-and-go references, then the constant-speed pass, with the encoder."""
    rng = _rngs(seed, s.name)
    segments, reference_times, pass_start = rail_programme(s)
    direction = np.array([0.0, 0.0, 1.0]) if s.zoom else np.array([1.0, 0.0, 0.0])
    cart = RailCart(segments, direction=direction, seed=int(rng["motion"].integers(2**31)))
    plate = scenes.rail_plate_placement(s.distance_m)
    travel = s.run_up_m + (s.frames - 1) * s.trigger_spacing_m
    if s.zoom:  # the pattern fills the view from the farthest trigger position
        size, texel = (0.5, 0.4), 0.0001
    else:  # a strip covering the sideways travel, centred on it
        plate["center_w"] = plate["center_w"] + direction * travel / 2
        size, texel = (travel + 0.25, 0.16), 0.00005
    scene = scenes.make_scene(
        s.scene,
        **plate,
        width_m=size[0],
        height_m=size[1],
        texel_m=texel,
        square_m=0.008,
        seed=seed,
    )
    c = rng["clocks"]
    clocks = {
        "camera": draw_clock(c, device_time_at_origin_s=c.uniform(100, 5000), drift_ppm=30),
        "rail": draw_clock(c, device_time_at_origin_s=c.uniform(1, 10), drift_ppm=20),
    }
    controller = clocks["rail"]
    first = int(np.ceil(controller.device_time(np.array([0.0]))[0] * CART_CONTROL_HZ))
    last = int(np.floor(controller.device_time(np.array([cart.duration_s]))[0] * CART_CONTROL_HZ))
    ticks = np.arange(first, last + 1, dtype=np.int64)
    tick_host = controller.host_time(ticks / CART_CONTROL_HZ)

    def next_tick(t_host: float) -> int:
        return int(ticks[np.searchsorted(tick_host, t_host)])

    trigger_ticks = [next_tick(t) for t in reference_times]
    for k in range(s.frames):
        position = s.run_up_m + k * s.trigger_spacing_m
        trigger_ticks.append(next_tick(cart.crossing_time(position, after_s=pass_start)))
    trigger_ticks_arr = np.asarray(trigger_ticks, dtype=np.int64)
    exposures = triggered(
        s.camera,
        controller.host_time(trigger_ticks_arr / CART_CONTROL_HZ),
        reference=[True] * s.frames + [False] * s.frames,
        index=list(range(s.frames)) * 2,
    )
    encoder = simulate_rail_encoder(
        ticks,
        cart.travel(tick_host),
        cart.speed_setpoint(tick_host),
        trigger_ticks_arr,
        controller,
        Latency(min_s=0.0003, jitter_s=0.0003),
        rng["rail"],
        rate_hz=CART_CONTROL_HZ,
    )
    return VirtualRun(
        scenario=s,
        seed=seed,
        motion=cart,
        scene=scene,
        exposures=exposures,
        camera_clock=clocks["camera"],
        camera_host_s=_camera_host_times(s, exposures, rng["camera"]),
        streams={"rail": encoder},
        truth_extra={"rail": {"trigger_ticks": trigger_ticks_arr.tolist()}},
    )


def build_run(scenario: Scenario, seed: int) -> VirtualRun:
    if isinstance(scenario, RailScenario):
        return build_rail_run(scenario, seed)
    return build_robot_run(scenario, seed)


# --- rendering, in worker processes ---------------------------------------------------------

_WORKER: dict[str, Any] = {}


def _init_worker(run: VirtualRun) -> None:
    cv2.setNumThreads(1)  # one process per core; OpenCV's own threads would oversubscribe
    _WORKER["run"] = run


def _render(index: int) -> tuple[bytes, float]:
    """Render frame ``index`` of the run set up by ``_init_worker``; returns (mono8, blur_px)."""
    run: VirtualRun = _WORKER["run"]
    camera = run.scenario.camera
    exposure = run.exposures[index]
    r, p = exposure_poses(run.motion, run.scene, camera, exposure)
    irradiance = imaging.render_exposure(
        run.scene, camera.camera_matrix, (camera.width, camera.height), r, p
    )
    noise = np.random.default_rng([run.seed, index, 0xC0FFEE])
    exposure_scale = camera.exposure_s / 0.1 if camera.triggered else camera.exposure_s / 0.03
    image = imaging.sensor_readout(
        irradiance,
        noise,
        full_well_e=camera.electrons_at_white,
        exposure_scale=min(exposure_scale, 1.0),
    )
    blur = true_blur_px(run.motion, run.scene, camera, exposure)
    return image.tobytes(), blur


def rendered_frames(run: VirtualRun, *, workers: int) -> Iterator[tuple[bytes, float]]:
    """The run's frames in order, rendered by ``workers`` processes.

    Workers are spawned, not forked: a fork would inherit OpenCV's thread pool mid-state.
    """
    indices = range(len(run.exposures))
    if workers <= 1:
        _WORKER["run"] = run
        yield from map(_render, indices)
        return
    context = multiprocessing.get_context("spawn")
    with context.Pool(workers, initializer=_init_worker, initargs=(run,)) as pool:
        yield from pool.imap(_render, indices, chunksize=1)


# --- writing -------------------------------------------------------------------------------------


def _rig_record(run: VirtualRun) -> dict[str, Any]:
    s = run.scenario
    camera = s.camera
    devices: dict[str, Any] = {
        "camera": {
            "backend": "simulated",
            "model": "Point Grey Flea2 (virtual, GenICam view)",
            "width": camera.width,
            "height": camera.height,
            "pixel_format": camera.pixel_format,
            "exposure_s": camera.exposure_s,
            "gain_db": camera.gain_db,
            "nominal_frame_rate_hz": camera.nominal_fps,
            "trigger_mode": "hardware" if camera.triggered else "free_run",
            "timestamp_tick_hz": camera.tick_hz,
        }
    }
    if isinstance(s, RobotScenario):
        fog, gx1, mocap = FogModel(), Gx1Model(), MocapModel(loss=s.mocap_loss)
        devices["fog"] = {
            "backend": "simulated",
            "model": "Fizoptika VG941-3MD",
            "port": "virtual",
            "baud": 115200,
            "rate_hz": fog.rate_hz,
            "frame_spec": "fog_vg941_3md",
            "angle_lsb_rad": fog.angle_lsb_rad,
        }
        devices["imu"] = {
            "backend": "simulated",
            "model": "MicroStrain 3DM-GX1",
            "port": "virtual",
            "baud": 115200,
            "firmware": gx1.firmware,
            "serial_number": gx1.serial_number,
            "command": "0x01 raw sensor, continuous",
            "period_s": gx1.period_s,
            "timer_tick_s": GX1_TICK_S,
            "gain_scales": {
                "gyro": gx1.gain_scale_gyro,
                "accel": gx1.gain_scale_accel,
                "mag": gx1.gain_scale_mag,
            },
        }
        devices["mocap"] = {
            "backend": "simulated",
            "model": "OptiTrack S250e, Motive",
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
        }
    else:
        devices["rail"] = {
            "backend": "simulated",
            "model": "Quanser IP02 cart, Simulink speed controller",
            "rate_hz": CART_CONTROL_HZ,
            "encoder_m_per_count": ENCODER_M_PER_COUNT,
            "trigger_spacing_m": s.trigger_spacing_m,
        }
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
    """
    camera = scenario.camera
    record: dict[str, Any] = {
        "camera_matrix": camera.camera_matrix.tolist(),
        "distortion": [0.0, 0.0, 0.0, 0.0, 0.0],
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


#: Streams whose wire fields map one to one onto their message builder: builder, topic, sequence.
_FLAT_STREAMS: dict[str, tuple[Callable[..., dict[str, Any]], topics.Topic, str]] = {
    "fog": (messages.fog_sample, topics.FOG, "counter"),
    "imu": (messages.gx1_raw_sample, topics.IMU, "timer_ticks"),
    "rail": (messages.rail_encoder_sample, topics.RAIL, "sample_index"),
}


def _stream_messages(
    name: str, samples: SensorSamples, origin_ns: int
) -> Iterator[tuple[int, topics.Topic, dict[str, Any], int, int]]:
    """(log_time, topic, message, publish_time, sequence) for every sample of a sensor stream."""
    host_ns = origin_ns + np.round(samples.host_s * 1e9).astype(np.int64)
    device_ns = np.round(samples.device_s * 1e9).astype(np.int64)
    f = {key: value.tolist() for key, value in samples.fields.items()}
    mocap = MocapModel()
    for i in range(len(samples)):
        t, d = int(host_ns[i]), int(device_ns[i])
        if name in _FLAT_STREAMS:  # the sample's fields are the builder's keywords, one to one
            build, topic, sequence = _FLAT_STREAMS[name]
            msg = build(host_ns=t, **{key: column[i] for key, column in f.items()})
            yield t, topic, msg, d, f[sequence][i]
        elif name == "mocap":
            body = messages.natnet_rigid_body(
                body_id=mocap.body_id,
                name=mocap.body_name,
                position=f["position"][i],
                orientation_xyzw=f["orientation_xyzw"][i],
                mean_error=0.0004,
                tracking_valid=True,
            )
            markers = [
                messages.natnet_marker(
                    model_id=mocap.body_id, marker_id=j + 1, position=xyz, size=0.014
                )
                for j, xyz in enumerate(f["markers"][i])
            ]
            frame = messages.natnet_frame(
                host_ns=t,
                natnet_version=mocap.natnet_version,
                frame_number=f["frame_number"][i],
                timestamp_s=f["timestamp_s"][i],
                stamp_camera_mid_exposure=f["stamp_camera_mid_exposure"][i],
                stamp_data_received=f["stamp_data_received"][i],
                stamp_transmit=f["stamp_transmit"][i],
                hires_clock_hz=mocap.hires_clock_hz,
                rigid_bodies=[body],
                labeled_markers=markers,
            )
            yield t, topics.MOCAP_FRAME, frame, d, f["frame_number"][i]
            pose = messages.pose_stamped(
                host_ns=t, position=f["position"][i], orientation_xyzw=f["orientation_xyzw"][i]
            )
            yield t, topics.mocap_pose(mocap.body_name), pose, d, f["frame_number"][i]


def _diagnostics(
    run: VirtualRun, origin_ns: int, end_s: float
) -> Iterator[tuple[int, dict[str, Any]]]:
    """Once a second, what the recorder would report per device over the last second."""
    host = {"camera": run.camera_host_s, **{k: v.host_s for k, v in run.streams.items()}}
    frame_numbers = run.streams["mocap"].fields["frame_number"] if "mocap" in run.streams else None
    for second in range(1, int(np.floor(end_s)) + 1):
        statuses = []
        for device, times in host.items():
            lo, hi = np.searchsorted(times, [second - 1.0, float(second)])
            values: dict[str, Any] = {
                "rate_hz": round(float(hi - lo), 3),
                "samples_total": int(hi),
                "device_lost": 0,
                "bad_checksums": 0,
                "incomplete_frames": 0,
                "recorder_dropped": 0,
            }
            if device == "mocap" and frame_numbers is not None and hi > lo:
                span = frame_numbers[max(lo - 1, 0) : hi]
                values["device_lost"] = int(np.sum(np.diff(span) - 1))
            statuses.append(
                messages.diagnostic_status(name=f"lbds/{device}", hardware_id=device, values=values)
            )
        yield (
            origin_ns + int(second * 1e9),
            messages.diagnostic_array(host_ns=origin_ns + int(second * 1e9), statuses=statuses),
        )


def _merge(
    streams: dict[str, Iterator[tuple[int, topics.Topic, dict[str, Any], int, int]]],
    diagnostics: Iterator[tuple[int, dict[str, Any]]],
    camera_ns: NDArray[np.int64],
) -> Iterator[tuple[str, Any]]:
    """Every message source merged in host-time order: ("camera", index) or ("msg", ...)."""
    sources: list[Iterator[tuple[int, str, Any]]] = [
        ((t, "msg", (topic, msg, t, d, seq)) for t, topic, msg, d, seq in it)
        for it in streams.values()
    ]
    sources.append((t, "msg", (topics.DIAGNOSTICS, msg, t, t, 0)) for t, msg in diagnostics)
    sources.append((int(t), "camera", i) for i, t in enumerate(camera_ns))
    for _, kind, payload in heapq.merge(*sources, key=lambda event: event[0]):
        yield kind, payload


def _write_truth(
    run: VirtualRun,
    origin_ns: int,
    frames: list[dict[str, Any]],
    json_path: Path,
    npz_path: Path,
) -> None:
    """The ground truth: clock maps, exposures and blur per frame, calibration, 1 kHz poses."""
    s = run.scenario
    camera = s.camera
    clocks = {"camera": run.camera_clock.to_json()}
    clocks |= {name: samples.clock.to_json() for name, samples in run.streams.items()}
    truth = {
        "format": "lbds-truth",
        "scenario": s.name,
        "seed": run.seed,
        "time_origin_ns": origin_ns,
        "time_model": (
            "t_host_s = rate * t_device_s + offset_s; t_host_s counts from time_origin_ns; "
            "t_device_s: camera device_timestamp / timestamp_tick_hz (the stamp event), fog "
            "counter_unwrapped / 600, imu timer_ticks_unwrapped * 0.0065536 (the continuous timer "
            "that the ticks floor), mocap stamp_camera_mid_exposure / hires_clock_hz, rail "
            "sample_index / 1000"
        ),
        "clocks": clocks,
        "camera": {
            "exposure_start_offset_s": camera.exposure_delay_s,
            "exposure_s": camera.exposure_s,
            "nominal_frame_rate_hz": camera.nominal_fps,
            "true_frame_rate_hz": 0.0 if camera.triggered else camera.true_fps,
            "model": asdict(camera),
        },
        "frames": frames,
        "calibration": calibration_record(s, run.scene),
        "scene": {
            "name": s.scene,
            "texel_m": run.scene.texel_m,
            "origin_w": run.scene.origin_w.tolist(),
            "axis_u_w": run.scene.axis_u_w.tolist(),
            "axis_v_w": run.scene.axis_v_w.tolist(),
            "tile": run.scene.tile,
        },
        "arrays": npz_path.name,
        **run.truth_extra,
    }
    if isinstance(s, RailScenario):
        truth["rail"] = {
            **truth.get("rail", {}),
            "speed_m_s": s.speed_m_s,
            "distance_m": s.distance_m,
            "zoom": s.zoom,
            "nominal_blur_px": 0.0 if s.zoom else s.blur_px,
        }
    json_path.write_text(json.dumps(truth, indent=1))
    t = np.arange(0.0, run.motion.duration_s, 1.0 / TRUTH_POSE_HZ)
    p, r = run.motion.pose(t)
    corners = run.scene.corners_uv
    corners_w = (
        run.scene.origin_w
        + corners[:, :1] * run.scene.axis_u_w
        + corners[:, 1:] * run.scene.axis_v_w
    )
    np.savez_compressed(
        npz_path,
        t_s=t,
        p_wc=p,
        q_wc_xyzw=Rotation.from_matrix(r).as_quat(),
        corners_w=corners_w,
    )


@dataclass(frozen=True)
class SimulationResult:
    recording: Path
    truth: Path
    frames: int
    duration_s: float
    message_counts: dict[str, int]


def simulate(
    scenario: Scenario,
    *,
    out: Path,
    seed: int = 0,
    workers: int = 2,
    progress: Progress | None = None,
) -> SimulationResult:
    """Simulate one scenario and write ``out`` (MCAP) and its truth files.

    Args:
        scenario: from :func:`lbds.dataset.virtual_rig.scenarios.scenario`.
        out: the ``.mcap`` to write; the truth goes beside it.
        seed: everything random follows from it (and the scenario's name).
        workers: processes that render frames.
        progress: called as ``progress(stage, done, total)``.
    """
    if out.suffix != ".mcap":
        raise ConfigError(f"--out {out}: the recording must be a .mcap file")
    run = build_run(scenario, seed)
    origin_ns = TIME_ORIGIN_NS + seed * 86_400_000_000_000
    camera = scenario.camera
    end_s = float(run.motion.duration_s)

    camera_ns = origin_ns + np.round(run.camera_host_s * 1e9).astype(np.int64)
    stream_iters = {name: _stream_messages(name, s, origin_ns) for name, s in run.streams.items()}
    truth_frames: list[dict[str, Any]] = []
    out.parent.mkdir(parents=True, exist_ok=True)
    frames = rendered_frames(run, workers=workers)
    with RecordingWriter(out) as writer:
        writer.add_metadata(
            topics.META_RUN,
            {
                "scenario": scenario.name,
                "source": "simulated",
                "seed": seed,
                "scene": scenario.scene,
                "speed_m_s": scenario.speed_m_s,
                "time_origin_ns": origin_ns,
                "lbds_version": lbds_version(),
            },
        )
        writer.add_metadata(topics.META_RIG, _rig_record(run))
        writer.add_metadata(topics.META_CALIBRATION, calibration_record(scenario, run.scene))
        pending = _merge(stream_iters, _diagnostics(run, origin_ns, end_s), camera_ns)
        for kind, payload in pending:
            if kind == "camera":
                index = payload
                exposure = run.exposures[index]
                data, blur = next(frames)
                host_ns = int(camera_ns[index])
                ticks = round(run.camera_clock.device_time(np.array([exposure.stamp_s]))[0]
                                  * camera.tick_hz)  # fmt: skip
                device_ns = round(ticks * 1e9 / camera.tick_hz)
                frame_id = exposure.frame_id + 1
                writer.write(
                    topics.CAMERA_IMAGE,
                    messages.image(
                        host_ns=host_ns,
                        width=camera.width,
                        height=camera.height,
                        encoding="mono8",
                        data=data,
                        frame_id="camera_optical",
                    ),
                    log_time_ns=host_ns,
                    publish_time_ns=device_ns,
                    sequence=frame_id,
                )
                writer.write(
                    topics.CAMERA_INFO,
                    messages.camera_frame_info(
                        host_ns=host_ns,
                        frame_id=frame_id,
                        device_timestamp=ticks,
                        timestamp_tick_hz=camera.tick_hz,
                        exposure_s=camera.exposure_s,
                        gain_db=camera.gain_db,
                        frame_rate_hz=camera.nominal_fps,
                        trigger_mode="hardware" if camera.triggered else "free_run",
                        pixel_format=camera.pixel_format,
                    ),
                    log_time_ns=host_ns,
                    publish_time_ns=device_ns,
                    sequence=frame_id,
                )
                truth_frames.append(
                    {
                        "frame_id": frame_id,
                        "t_exposure_s": [exposure.start_s, exposure.end_s],
                        "blur_px": blur,
                        "reference": exposure.reference,
                        "trigger_index": exposure.trigger_index,
                    }
                )
                if progress:
                    progress("frames", len(truth_frames), len(run.exposures))
            else:
                topic, msg, log_ns, publish_ns, seq = payload
                writer.write(
                    topic, msg, log_time_ns=log_ns, publish_time_ns=publish_ns, sequence=seq
                )
        counts = dict(writer.message_counts)

    truth_json, truth_npz = truth_paths(out)
    _write_truth(run, origin_ns, truth_frames, truth_json, truth_npz)
    log.info("simulated %s: %d frames over %.1f s", scenario.name, len(truth_frames), end_s)
    return SimulationResult(out, truth_json, len(truth_frames), end_s, counts)
