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
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from lbds.acquire import messages
from lbds.acquire.virtual_rig import imaging
from lbds.acquire.virtual_rig.camera import render_irradiance, true_blur_px
from lbds.acquire.virtual_rig.records import calibration_record, rig_record, true_calibration
from lbds.acquire.virtual_rig.runs import VirtualRun, build_run
from lbds.acquire.virtual_rig.scenarios import CameraModel, RailScenario, Scenario
from lbds.acquire.virtual_rig.sensors import MocapModel, SensorSamples
from lbds.acquire.virtual_rig.sharp_references import SharpReferenceWriter, sharp_path
from lbds.schemas import lbds_version, software_versions, topics
from lbds.schemas.errors import ConfigError
from lbds.schemas.outputs import atomic_output, create_folder, remove_all, write_text
from lbds.schemas.recording.writer import RecordingWriter

log = logging.getLogger(__name__)

Progress = Callable[[str, int, int], None]

#: Host wall-clock time of the run's origin: 2013-05-20 08:00 UTC plus one day per seed.
TIME_ORIGIN_NS = 1_369_036_800_000_000_000
DAY_NS = 86_400_000_000_000
#: A run's origin is one day later per seed, modulo this many days (about 27 years), so that
#: every seed up to 2³²−1 gives a time that int64 nanoseconds hold.
ORIGIN_DAYS = 10_000
TRUTH_POSE_HZ = 1000.0


def truth_paths(recording: Path) -> tuple[Path, Path]:
    """``run.truth.json`` and ``run.truth.npz`` beside ``run.mcap``."""
    stem = recording.with_suffix("")
    return stem.with_name(stem.name + ".truth.json"), stem.with_name(stem.name + ".truth.npz")


#: The sharp reference's exposure: short enough that nothing moves a tenth of a pixel (at
#: 100 °/s and 1720 px focal length, 20 µs move a point 0.06 px).
SHARP_EXPOSURE_S = 20e-6


# --- rendering, in worker processes ---------------------------------------------------------

_WORKER: dict[str, Any] = {}


def init_render_worker(run: VirtualRun, sharp: bool = False) -> None:
    """Set up a rendering process; ``sharp``: render the sharp references too (lbds simulate;
    the live virtual camera does not)."""
    cv2.setNumThreads(1)  # one process per core; OpenCV's own threads would oversubscribe
    _WORKER["run"] = run
    _WORKER["sharp"] = sharp


def render_frame(
    index: int, exposure_s: float | None = None, gain_db: float | None = None
) -> tuple[bytes, float, bytes | None]:
    """Frame ``index`` of the run set up by ``init_render_worker``: (mono8 bytes, blur_px, the
    sharp reference's mono8 bytes or None).

    ``exposure_s`` and ``gain_db`` (the live virtual camera's, set by the recorder's adaptive
    exposure) replace the camera model's: the exposure starts when the run's does and
    lasts ``exposure_s``; the gain multiplies the read-out by ``10^((gain_db − model gain) / 20)``
    (shot noise stays that of the electrons the shorter exposure collects).

    The sharp reference (when the worker was set up for it, and for free-running cameras only: a
    rail set has frames taken at rest) is the scene at the exposure's middle instant (each row's
    own, under a rolling shutter), exposed for :data:`SHARP_EXPOSURE_S` and read out without
    noise at the frame's brightness.
    """
    run: VirtualRun = _WORKER["run"]
    camera = run.scenario.camera
    exposure = run.exposures[index]
    length = camera.exposure_s if exposure_s is None else float(exposure_s)
    if exposure_s is not None:
        exposure = replace(exposure, end_s=exposure.start_s + length)
    gain = 1.0 if gain_db is None else 10.0 ** ((gain_db - camera.gain_db) / 20.0)
    irradiance = render_irradiance(run.motion, run.scene, camera, exposure)
    noise = np.random.default_rng([run.seed, index, 0xC0FFEE])
    scale = min(_exposure_scale(camera, length), 1.0)
    image = imaging.sensor_readout(
        irradiance, noise, full_well_e=camera.electrons_at_white, exposure_scale=scale, gain=gain
    )
    blur = true_blur_px(run.motion, run.scene, camera, exposure)
    sharp = None
    if _WORKER.get("sharp") and not camera.triggered:
        middle = 0.5 * (exposure.start_s + exposure.end_s)
        instant = replace(
            exposure, start_s=middle - SHARP_EXPOSURE_S / 2, end_s=middle + SHARP_EXPOSURE_S / 2
        )
        still = render_irradiance(run.motion, run.scene, camera, instant)
        sharp = np.clip(np.rint(still * (255.0 * scale * gain)), 0, 255).astype(np.uint8).tobytes()
    return image.tobytes(), blur, sharp


def _exposure_scale(camera: CameraModel, exposure_s: float | None = None) -> float:
    """The frame's relative exposure (the mean electron count over the full well at white)."""
    length = camera.exposure_s if exposure_s is None else exposure_s
    if camera.reference_exposure_s > 0.0:
        return length / camera.reference_exposure_s
    return length / 0.1 if camera.triggered else length / 0.03


def rendered_frames(
    run: VirtualRun, *, workers: int
) -> Iterator[tuple[bytes, float, bytes | None]]:
    """The run's frames in order with their sharp references, rendered by ``workers`` processes.

    Workers are spawned, not forked: a fork would inherit OpenCV's thread pool mid-state.
    """
    indices = range(len(run.exposures))
    if workers <= 1:
        _WORKER.update(run=run, sharp=True)
        yield from map(render_frame, indices)
        return
    context = multiprocessing.get_context("spawn")
    with context.Pool(workers, initializer=init_render_worker, initargs=(run, True)) as pool:
        yield from pool.imap(render_frame, indices, chunksize=1)


# --- writing -------------------------------------------------------------------------------------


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
        "sensors": {name: samples.truth for name, samples in run.streams.items() if samples.truth},
        "camera": {
            "exposure_start_offset_s": camera.exposure_delay_s,
            "exposure_s": camera.exposure_s,
            "nominal_frame_rate_hz": camera.nominal_fps,
            "true_frame_rate_hz": 0.0 if camera.triggered else camera.true_fps,
            "line_delay_s": camera.line_delay_s,
            "readout_s": camera.readout_s,
            "lens": camera.lens,
            "model": asdict(camera),
        },
        "rig": {**asdict(s.rig)},
        "frames": frames,
        "calibration": true_calibration(run),
        "recorded_calibration": calibration_record(s, run.scene),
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
    write_text(json_path, json.dumps(truth, indent=1))
    t = np.arange(0.0, run.motion.duration_s, 1.0 / TRUTH_POSE_HZ)
    p, r = run.motion.pose(t)
    corners = run.scene.corners_uv
    corners_w = (
        run.scene.origin_w
        + corners[:, :1] * run.scene.axis_u_w
        + corners[:, 1:] * run.scene.axis_v_w
    )
    with atomic_output(npz_path) as temporary, temporary.open("wb") as sink:
        np.savez_compressed(
            sink, t_s=t, p_wc=p, q_wc_xyzw=Rotation.from_matrix(r).as_quat(), corners_w=corners_w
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
        scenario: from :func:`lbds.acquire.virtual_rig.scenarios.scenario`.
        out: the ``.mcap`` to write; the truth goes beside it.
        seed: everything random follows from it (and the scenario's name).
        workers: processes that render frames.
        progress: called as ``progress(stage, done, total)``.
    """
    if out.suffix != ".mcap":
        raise ConfigError(f"{out}: the recording must be a .mcap file", parameter="out")
    run = build_run(scenario, seed)
    origin_ns = TIME_ORIGIN_NS + (seed % ORIGIN_DAYS) * DAY_NS
    end_s = float(run.motion.duration_s)

    camera_ns = origin_ns + np.round(run.camera_host_s * 1e9).astype(np.int64)
    stream_iters = {name: _stream_messages(name, s, origin_ns) for name, s in run.streams.items()}
    truth_frames: list[dict[str, Any]] = []
    create_folder(out.parent)
    frames = rendered_frames(run, workers=workers)
    camera = scenario.camera
    made: list[Path] = []  # the temporary files, named before they exist
    sharp: SharpReferenceWriter | None = None
    try:
        if not camera.triggered:
            sharp = SharpReferenceWriter(
                sharp_path(out),
                count=len(run.exposures),
                height=camera.height,
                width=camera.width,
                made=made,
            )
        with atomic_output(out) as partial:  # renamed once the truth files are written too
            counts = _write_recording(partial, run, origin_ns, frames, camera_ns, stream_iters,
                                      truth_frames, sharp, progress)  # fmt: skip
            truth_json, truth_npz = truth_paths(out)
            _write_truth(run, origin_ns, truth_frames, truth_json, truth_npz)
            if sharp is not None:
                sharp.finish()
    except BaseException:
        if sharp is not None:
            sharp.abort()
        remove_all(made)
        raise
    log.info("simulated %s: %d frames over %.1f s", scenario.name, len(truth_frames), end_s)
    return SimulationResult(out, truth_json, len(truth_frames), end_s, counts)


def _write_recording(
    path: Path,
    run: VirtualRun,
    origin_ns: int,
    frames: Iterator[tuple[bytes, float, bytes | None]],
    camera_ns: NDArray[np.int64],
    stream_iters: dict[str, Iterator[tuple[int, topics.Topic, dict[str, Any], int, int]]],
    truth_frames: list[dict[str, Any]],
    sharp_frames: SharpReferenceWriter | None,
    progress: Progress | None,
) -> dict[str, int]:
    """The recording of a run; each frame's truth appended to ``truth_frames``, its sharp
    reference (free-running cameras) to ``sharp_frames``."""
    scenario = run.scenario
    camera = scenario.camera
    end_s = float(run.motion.duration_s)
    with RecordingWriter(path) as writer:
        writer.add_metadata(
            topics.META_RUN,
            {
                "scenario": scenario.name,
                "source": "simulated",
                "seed": run.seed,
                "scene": scenario.scene,
                "speed_m_s": scenario.speed_m_s,
                "time_origin_ns": origin_ns,
                "lbds_version": lbds_version(),
                "software": software_versions(),
            },
        )
        writer.add_metadata(topics.META_RIG, rig_record(run))
        writer.add_metadata(topics.META_CALIBRATION, calibration_record(scenario, run.scene))
        pending = _merge(stream_iters, _diagnostics(run, origin_ns, end_s), camera_ns)
        for kind, payload in pending:
            if kind == "camera":
                index = payload
                exposure = run.exposures[index]
                data, blur, sharp = next(frames)
                if sharp is not None and sharp_frames is not None:
                    sharp_frames.append(exposure.frame_id + 1, sharp)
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
        return dict(writer.message_counts)
