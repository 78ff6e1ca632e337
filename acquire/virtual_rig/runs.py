"""A scenario's run of the virtual rig: motion, scene, exposures and sensor samples.

:func:`build_run` assembles, deterministically from the seed, everything a run is made of
before anything is rendered or written: the true motion, the scene, the camera's exposures and
its clock, and every sensor's samples as the devices would put them on the wire.
:mod:`lbds.acquire.virtual_rig.simulate` renders and writes it; the emulators serve it live.
"""

import zlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from lbds.acquire.virtual_rig import scenes
from lbds.acquire.virtual_rig.camera import Exposure, free_running, triggered
from lbds.acquire.virtual_rig.clocks import Latency, draw_clock
from lbds.acquire.virtual_rig.frames import mounting_rotations
from lbds.acquire.virtual_rig.motion import (
    CART_CONTROL_HZ,
    HandCarriedForward,
    HandHeld,
    Motion,
    RailCart,
    RailSegment,
    WalkingRobot,
)
from lbds.acquire.virtual_rig.scenarios import (
    CalibScenario,
    HandheldScenario,
    RailScenario,
    RobotScenario,
    Scenario,
)
from lbds.acquire.virtual_rig.sensors import (
    MocapModel,
    SensorSamples,
    simulate_fog,
    simulate_gx1,
    simulate_mocap,
    simulate_rail_encoder,
)
from lbds.schemas.arrays import FloatArray
from lbds.schemas.clock import ClockMap

REFERENCE_SPEED_M_S = 0.05  # the stop-and-go pass that takes the sharp references
RETURN_SPEED_M_S = -0.10
SETTLE_S = 0.3


@dataclass
class VirtualRun:
    """Everything a scenario's run is made of, before it is written.

    ``R_camera_fog`` and ``R_camera_imu`` are the rig's true gyro mountings (the nominal ones
    turned by the rig's mounting error); the camera's true lens is ``scenario.camera``'s.
    """

    scenario: Scenario
    seed: int
    motion: Motion
    scene: scenes.PlanarScene
    exposures: list[Exposure]
    camera_clock: ClockMap
    camera_host_s: FloatArray
    streams: dict[str, SensorSamples]
    truth_extra: dict[str, Any] = field(default_factory=dict)
    R_camera_fog: FloatArray = field(default_factory=lambda: mounting_rotations(
        error_deg=0.0, rig_seed=0)[0])  # fmt: skip
    R_camera_imu: FloatArray = field(default_factory=lambda: mounting_rotations(
        error_deg=0.0, rig_seed=0)[1])  # fmt: skip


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
    ends = np.array([e.end_s for e in exposures]) + scenario.camera.readout_s  # the last row
    return Latency(min_s=scenario.camera.transfer_s, jitter_s=0.002).receive_times(rng, ends)


def build_robot_run(s: RobotScenario, seed: int) -> VirtualRun:
    """A SensoRHex run: the walking camera, its FOG, IMU and OptiTrack (or, for a
    :class:`CalibScenario`, the hand-held rig in front of its board: :func:`build_calib_run`)."""
    if isinstance(s, CalibScenario):
        return build_calib_run(s, seed)
    if isinstance(s, HandheldScenario):
        return build_handheld_run(s, seed)
    rng = _rngs(seed, s.name)
    motion = WalkingRobot(s.speed_m_s, s.duration_s, seed=int(rng["motion"].integers(2**31)))
    start_height = float(motion.start_w[1])
    wall = scenes.robot_wall_placement(
        s.speed_m_s * s.duration_s + s.final_distance_m, center_height_m=start_height
    )
    scene = scenes.make_scene(
        s.scene, **wall, width_m=2.0, texel_m=0.0005, tile=True, square_m=0.04, seed=seed
    )
    return _sensor_run(s, seed, rng, motion, scene)


def _sensor_run(
    s: RobotScenario,
    seed: int,
    rng: dict[str, np.random.Generator],
    motion: Motion,
    scene: scenes.PlanarScene,
    truth_extra: dict[str, Any] | None = None,
) -> VirtualRun:
    """A robot-like run of a motion and a scene: camera, FOG, IMU and OptiTrack."""
    r_camera_fog, r_camera_imu = mounting_rotations(
        error_deg=s.rig.mounting_error_deg, rig_seed=s.rig.rig_seed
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
        r_camera_fog=r_camera_fog,
    )
    imu = simulate_gx1(
        motion,
        clocks["imu"],
        Latency(min_s=23 * 10 / 115200, jitter_s=0.0001, poll_s=serial_poll_s),
        rng["imu"],
        r_camera_imu=r_camera_imu,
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
        truth_extra={"mocap": mocap_truth, **(truth_extra or {})},
        R_camera_fog=r_camera_fog,
        R_camera_imu=r_camera_imu,
    )


def build_handheld_run(s: HandheldScenario, seed: int) -> VirtualRun:
    """The rig carried forward past a wall, with its FOG, IMU and OptiTrack."""
    rng = _rngs(seed, s.name)
    motion = HandCarriedForward(
        s.speed_m_s,
        s.duration_s,
        distance_m=s.distance_m,
        seed=int(rng["motion"].integers(2**31)),
        last_turn_deg=s.last_turn_deg,
    )
    scene = scenes.make_scene(
        s.scene,
        center_w=np.array([-s.distance_m, motion.height_m, -0.5 * s.speed_m_s * s.duration_s]),
        normal_w=np.array([1.0, 0.0, 0.0]),
        up_w=np.array([0.0, 1.0, 0.0]),
        width_m=2.0,
        texel_m=0.001,
        tile=True,
        square_m=0.08,
        seed=seed,
    )
    return _sensor_run(s, seed, rng, motion, scene)


#: The board's centre in the hand-held run's world (OptiTrack's, y up): on a stand 1.2 m high.
CALIB_BOARD_CENTER_W = np.array([0.0, 1.2, 0.0])
#: Texel of the calibration board, metres (finer than a pixel's footprint at the nearest view).
CALIB_TEXEL_M = 0.0004


def calib_distance_m(s: CalibScenario) -> tuple[float, float]:
    """How far the hand keeps the camera from the board: ``s.distance_m`` (the fisheye's
    ``s.fisheye_distance_m``), moved out for a narrow lens until, from the nearest point, a
    circle around the inner corners (their half diagonal plus a square) fits in 90 % of the
    shorter half side of the image, whatever the roll. The range keeps its width."""
    camera = s.camera.true_camera()
    nearest, farthest = s.fisheye_distance_m if camera.lens_model == "fisheye" else s.distance_m
    cx, cy = camera.camera_matrix[0, 2], camera.camera_matrix[1, 2]
    ray = camera.unproject(np.array([cx, cy + 0.9 * min(cx, cy)]))
    half_angle = float(np.arctan2(np.hypot(ray[0], ray[1]), ray[2]))
    radius_m = calib_board_radius_m(s)
    near = max(nearest, radius_m / float(np.tan(half_angle)))
    return near, near + farthest - nearest


def calib_board_radius_m(s: CalibScenario) -> float:
    """Radius of a circle around the board's centre holding its inner corners and a square
    more on every side (what the detector needs to see), metres."""
    cols, rows = s.board_corners
    return 0.5 * float(np.hypot(cols + 1, rows + 1)) * s.square_m


def calib_field_deg(s: CalibScenario) -> tuple[float, float]:
    """Half fields of view of the true camera along its x and y, degrees: the angles from the
    optical axis to the middles of the image's left/right and top/bottom edges (the nearer of
    each pair)."""
    camera = s.camera.true_camera()
    cx, cy = camera.camera_matrix[0, 2], camera.camera_matrix[1, 2]
    width, height = s.camera.image_size
    edges = np.array([[0.0, cy], [width - 1.0, cy], [cx, 0.0], [cx, height - 1.0]])
    rays = camera.unproject(edges)
    angles = np.rad2deg(np.arctan2(np.hypot(rays[:, 0], rays[:, 1]), rays[:, 2]))
    return float(min(angles[0], angles[1])), float(min(angles[2], angles[3]))


def build_calib_run(s: CalibScenario, seed: int) -> VirtualRun:
    """The rig moved by hand in front of a checkerboard, with its FOG, IMU and OptiTrack."""
    rng = _rngs(seed, s.name)
    cols, rows = s.board_corners
    board = scenes.make_scene(
        "checkerboard",
        center_w=CALIB_BOARD_CENTER_W,
        normal_w=np.array([0.0, 0.0, 1.0]),
        up_w=np.array([0.0, 1.0, 0.0]),
        width_m=(cols + 3) * s.square_m,
        height_m=(rows + 3) * s.square_m,
        texel_m=CALIB_TEXEL_M,
        square_m=s.square_m,
    )
    near, far = calib_distance_m(s)
    motion = HandHeld(
        s.duration_s,
        CALIB_BOARD_CENTER_W,
        distance_m=(near, far),
        seed=int(rng["motion"].integers(2**31)),
        aim_m=0.04 * near,  # the board's centre wanders ±2.3° off the optical axis
        field_deg=calib_field_deg(s),  # ... and is brought to the image's edges and corners
        board_radius_m=calib_board_radius_m(s),
    )
    # The target frame of lbds calibrate: corner id r · COLS + c at (c, r, 0) · square; its z
    # axis into the board.
    r_world_target = np.column_stack(
        [board.axis_u_w, board.axis_v_w, np.cross(board.axis_u_w, board.axis_v_w)]
    )
    corner0 = board.origin_w + board.corners_uv[0, 0] * board.axis_u_w
    corner0 = corner0 + board.corners_uv[0, 1] * board.axis_v_w
    extra = {
        "target": s.target_spec,
        "target_pose": {
            "R_world_target": r_world_target.tolist(),
            "p_world_target": corner0.tolist(),
            "distance_m": list(motion.distance_m),
        },
    }
    return _sensor_run(s, seed, rng, motion, board, extra)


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
