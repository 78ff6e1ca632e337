"""True camera motion of the virtual rig: the rail cart, the walking hexapod, the hand.

Pure numpy, no I/O. A motion is a function of time: ``pose(t_s)`` returns the camera centre and
orientation in the world frame for any array of times, so every sensor samples the same truth at
its own instants without interpolating a pre-sampled track.

Frames (thesis §2.3.1, Fig. 2.6, §4.4):
    * camera: x right, y down, z along the optical axis (OpenCV). The thesis's roll is about z,
      pitch about x, yaw about y.
    * rail world: the camera frame at the start of the run; the cart moves along +x (§4.2) or,
      for the zoom set, along +z towards the pattern (§4.3).
    * robot world: OptiTrack's, y up, the robot walking along -z (§4.4); at rest the camera looks
      along -z with its y axis pointing down, i.e. ``R_wc = diag(1, -1, -1)``.
"""

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from lbds.schemas.arrays import FloatArray
from lbds.schemas.errors import InputError

#: Camera orientation of the walking robot at rest, in OptiTrack's y-up world.
ROBOT_CAMERA_AT_REST: FloatArray = np.diag([1.0, -1.0, -1.0])


class Motion(Protocol):
    """A camera trajectory that can be evaluated at any time in ``[0, duration_s]``."""

    duration_s: float

    def pose(self, t_s: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Camera pose at times ``t_s``.

        Args:
            t_s: (N,) seconds on the true (host) timeline.

        Returns:
            p_wc: (N, 3) camera centre in the world, metres.
            R_wc: (N, 3, 3) camera-to-world rotations.
        """
        ...


def rotation_xyz(angles: FloatArray, axes: str) -> FloatArray:
    """Rotation matrices composed of elementary rotations, applied in the order of ``axes``.

    Args:
        angles: (N, len(axes)) radians.
        axes: e.g. ``"yxz"`` gives ``R = Ry(a0) @ Rx(a1) @ Rz(a2)``.

    Returns:
        (N, 3, 3)
    """
    n = angles.shape[0]
    out = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    for k, axis in enumerate(axes):
        c, s = np.cos(angles[:, k]), np.sin(angles[:, k])
        r = np.zeros((n, 3, 3))
        i, j = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}[axis]
        m = 3 - i - j
        r[:, m, m] = 1.0
        r[:, i, i] = c
        r[:, j, j] = c
        r[:, i, j] = -s
        r[:, j, i] = s
        out = out @ r
    return out


def angular_velocity(motion: Motion, t_s: FloatArray, *, h_s: float = 1e-4) -> FloatArray:
    """Angular velocity in the camera frame by a central difference of the orientation.

    Args:
        t_s: (N,) seconds.

    Returns:
        (N, 3) rad/s about the camera's x, y, z axes.
    """
    _, r0 = motion.pose(t_s - h_s)
    _, r1 = motion.pose(t_s + h_s)
    d = np.einsum("nji,njk->nik", r0, r1)  # R0^T R1, the rotation over 2h in camera axes
    skew = 0.5 * (d - np.swapaxes(d, 1, 2))
    return np.stack([skew[:, 2, 1], skew[:, 0, 2], skew[:, 1, 0]], axis=1) / (2 * h_s)


def acceleration(motion: Motion, t_s: FloatArray, *, h_s: float = 1e-3) -> FloatArray:
    """Linear acceleration of the camera centre in the world frame, (N, 3) m/s²."""
    p0, _ = motion.pose(t_s - h_s)
    p1, _ = motion.pose(t_s)
    p2, _ = motion.pose(t_s + h_s)
    return (p0 - 2 * p1 + p2) / h_s**2


# --- the rail cart (§4.2, Fig. 4.2) --------------------------------------------------------------

#: First-order lag of the speed controller: 10–90 % rise of 2.2 τ ≈ 40 ms (Fig. 4.2).
CART_LAG_S = 0.040 / 2.2
#: Speed ripple at 10 cm/s (Fig. 4.2: 0.17 cm/s), scaled in proportion to the speed.
CART_RIPPLE_AT_10CM_S = 0.0017
#: Frequencies of the ripple (motor and gear cogging), Hz.
CART_RIPPLE_HZ = (11.0, 23.0)
#: The controller's loop rate (Simulink), Hz: encoder samples and camera triggers fall on it.
CART_CONTROL_HZ = 1000.0


@dataclass(frozen=True)
class RailSegment:
    """Hold a speed set-point (m/s) for a duration (s)."""

    speed_m_s: float
    duration_s: float


@dataclass
class RailCart:
    """A cart on a 1-D rail following a sequence of speed set-points through the controller.

    The speed is the set-point through a first-order lag plus a ripple proportional to the speed,
    integrated on a fine grid. A first-order lag keeps the integral of the set-point, so a move at
    speed v for time d/v ends exactly d further on: stop-and-go reference positions are exact.

    Args:
        segments: the set-point programme.
        direction: unit vector of the cart's travel in the world (x for §4.2, z for §4.3).
        seed: phase of the ripple.
    """

    segments: list[RailSegment]
    direction: FloatArray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0]))
    seed: int = 0
    grid_hz: float = 20_000.0

    def __post_init__(self) -> None:
        self.duration_s = float(sum(s.duration_s for s in self.segments))
        n = int(np.ceil(self.duration_s * self.grid_hz)) + 1
        self.t_grid = np.arange(n) / self.grid_hz
        self.setpoint = self._setpoint(self.t_grid)
        dt = 1.0 / self.grid_hz
        from scipy.signal import lfilter  # imported here: scipy.signal takes 0.5 s to load

        alpha = dt / (CART_LAG_S + dt)
        speed, _ = lfilter(
            [alpha], [1.0, alpha - 1.0], self.setpoint, zi=[self.setpoint[0] * (1 - alpha)]
        )
        rng = np.random.default_rng(self.seed)
        phases = rng.uniform(0, 2 * np.pi, len(CART_RIPPLE_HZ))
        ripple = sum(
            np.sin(2 * np.pi * f * self.t_grid + ph)
            for f, ph in zip(CART_RIPPLE_HZ, phases, strict=False)
        ) / np.sqrt(len(CART_RIPPLE_HZ) / 2)
        self.speed = speed + ripple * CART_RIPPLE_AT_10CM_S * np.abs(speed) / 0.10
        self.position = np.concatenate(
            [[0.0], np.cumsum(0.5 * (self.speed[1:] + self.speed[:-1]) * dt)]
        )

    def _setpoint(self, t_s: FloatArray) -> FloatArray:
        ends = np.cumsum([s.duration_s for s in self.segments])
        index = np.minimum(np.searchsorted(ends, t_s, side="right"), len(self.segments) - 1)
        return np.array([s.speed_m_s for s in self.segments])[index]

    def travel(self, t_s: FloatArray) -> FloatArray:
        """Distance travelled along the rail, (N,) metres."""
        return np.interp(t_s, self.t_grid, self.position)

    def speed_setpoint(self, t_s: FloatArray) -> FloatArray:
        """The controller's set-point, (N,) m/s."""
        return self._setpoint(np.asarray(t_s, dtype=float))

    def crossing_time(self, distance_m: float, *, after_s: float = 0.0) -> float:
        """First time after ``after_s`` at which the cart passes ``distance_m`` moving forward."""
        start = int(np.searchsorted(self.t_grid, after_s))
        ahead = np.nonzero(self.position[start:] >= distance_m)[0]
        if ahead.size == 0:
            raise InputError(f"the cart never reaches {distance_m} m after {after_s} s")
        i = start + int(ahead[0])
        x0, x1 = self.position[i - 1], self.position[i]
        return float(self.t_grid[i - 1] + (distance_m - x0) / (x1 - x0) / self.grid_hz)

    def pose(self, t_s: FloatArray) -> tuple[FloatArray, FloatArray]:
        t = np.asarray(t_s, dtype=float)
        p = self.travel(t)[:, None] * self.direction[None, :]
        return p, np.broadcast_to(np.eye(3), (t.shape[0], 3, 3)).copy()


# --- the walking hexapod (§2.3, §4.4, Fig. 3.7) --------------------------------------------------

#: Natural frequencies (Hz) and decay times (s) of the body's response to a leg touchdown, for
#: (roll about z, pitch about x, yaw about y) and (x lateral, y vertical, z surge).
BODY_ROTATION_MODES = ((9.0, 0.045), (7.0, 0.055), (5.0, 0.060))
BODY_TRANSLATION_MODES = ((6.0, 0.050), (8.0, 0.060), (10.0, 0.040))
#: A touchdown loads the leg over about this time constant: the response starts smoothly, so
#: accelerations stay finite (a few g at full speed, within the IMU's ±5 g).
TOUCHDOWN_ONSET_S = 0.015
#: Relative size of the rotation modes (roll, pitch, yaw): pitch dominates a hexapod's bounce.
BODY_ROTATION_WEIGHTS = (0.7, 1.0, 0.45)


def stride_frequency_hz(speed_m_s: float) -> float:
    """Stride frequency of the hexapod, growing with speed (0.8 Hz at 8 cm/s, 1.75 at 48)."""
    return 0.6 + 2.4 * speed_m_s


def touchdown_angle_rad(speed_m_s: float) -> float:
    """Typical amplitude of the body's angular response to one tripod touchdown.

    Grows with speed so that blur grows with speed (§4.4, Table 4.3): at 30 ms exposure this gives
    peak blur of a few px at 8 cm/s and tens of px at 48 cm/s.
    """
    return 0.0015 + 0.05 * speed_m_s


@dataclass
class WalkingRobot:
    """The camera on SensoRHex walking straight along -z at a mean speed.

    Each tripod touchdown (two per stride, with a little timing jitter) excites decaying
    oscillations of the body in roll, pitch, yaw and the three translations, with random
    amplitudes that grow with speed; between touchdowns they fade, so sharp and strongly blurred
    frames interleave. A slow heading wander and a stride-synchronous surge complete the motion.

    Args:
        speed_m_s: mean forward speed.
        duration_s: length of the run.
        seed: draws the touchdown jitter and amplitudes.
        start_w: (3,) camera centre at t = 0.
    """

    speed_m_s: float
    duration_s: float
    seed: int = 0
    start_w: FloatArray = field(default_factory=lambda: np.array([0.0, 0.30, 0.0]))

    def __post_init__(self) -> None:
        rng = np.random.default_rng(self.seed)
        period = 1.0 / (2.0 * stride_frequency_hz(self.speed_m_s))
        n = int(np.ceil((self.duration_s + 1.0) / period)) + 1
        jitter = rng.normal(0.0, 0.03 * period, n)
        self.touchdowns_s = -0.5 + np.arange(n) * period + jitter
        amp = touchdown_angle_rad(self.speed_m_s)
        side = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)  # left/right tripod
        lognormal = rng.lognormal(0.0, 0.35, (n, 3))
        signs = np.stack([side, rng.choice([-1.0, 1.0], n), side], axis=1)
        self.rotation_amplitudes = amp * np.asarray(BODY_ROTATION_WEIGHTS) * lognormal * signs
        bounce = 0.001 + 0.008 * self.speed_m_s  # metres: 1.6 mm at 8 cm/s, 4.8 mm at 48
        self.translation_amplitudes = (
            bounce * np.array([0.4, 1.0, 0.3]) * rng.lognormal(0.0, 0.3, (n, 3))
        ) * rng.choice([-1.0, 1.0], (n, 3))
        self.wander = rng.uniform(0, 2 * np.pi, 4)

    @staticmethod
    def _ringing(
        t_s: FloatArray,
        touchdowns: FloatArray,
        amplitudes: FloatArray,
        modes: tuple[tuple[float, float], ...],
    ) -> FloatArray:
        """Sum of damped sinusoids started smoothly at each touchdown, (N, 3)."""
        out = np.zeros((t_s.shape[0], 3))
        horizon = 6 * max(tau for _, tau in modes)
        for k, t0 in enumerate(touchdowns):
            lo, hi = np.searchsorted(t_s, [t0, t0 + horizon])
            if lo == hi:
                continue
            dt = t_s[lo:hi] - t0
            onset = 1.0 - np.exp(-dt / TOUCHDOWN_ONSET_S)
            for d, (freq, tau) in enumerate(modes):
                ring = np.exp(-dt / tau) * np.sin(2 * np.pi * freq * dt)
                out[lo:hi, d] += amplitudes[k, d] * onset * ring
        return out

    def pose(self, t_s: FloatArray) -> tuple[FloatArray, FloatArray]:
        t = np.asarray(t_s, dtype=float)
        order = np.argsort(t, kind="stable")
        ts = t[order]
        rot = self._ringing(ts, self.touchdowns_s, self.rotation_amplitudes, BODY_ROTATION_MODES)
        trans = self._ringing(
            ts, self.touchdowns_s, self.translation_amplitudes, BODY_TRANSLATION_MODES
        )
        w = self.wander
        yaw_wander = 0.025 * np.sin(2 * np.pi * 0.07 * ts + w[0]) + 0.012 * np.sin(
            2 * np.pi * 0.19 * ts + w[1]
        )
        f_step = 2.0 * stride_frequency_hz(self.speed_m_s)
        surge = 0.12 * self.speed_m_s / (2 * np.pi * f_step) * np.sin(2 * np.pi * f_step * ts)
        roll, pitch, yaw = rot[:, 0], rot[:, 1], rot[:, 2] + yaw_wander
        # Deviations in the camera frame: R_wc = R_rest @ Ry(yaw) @ Rx(pitch) @ Rz(roll).
        r = ROBOT_CAMERA_AT_REST @ rotation_xyz(np.stack([yaw, pitch, roll], axis=1), "yxz")
        forward = self.speed_m_s * ts + surge
        p = np.empty((ts.shape[0], 3))
        p[:, 0] = self.start_w[0] + trans[:, 0]
        p[:, 1] = self.start_w[1] + trans[:, 1]
        p[:, 2] = self.start_w[2] - forward + trans[:, 2]
        out_p = np.empty_like(p)
        out_r = np.empty_like(r)
        out_p[order] = p
        out_r[order] = r
        return out_p, out_r


# --- the rig moved by hand in front of a calibration board ---------------------------------------

#: Frequencies (Hz) of the hand's slow sweeps and of its quicker twists; sinusoids per signal.
HAND_SWEEP_HZ = (0.08, 0.40)
HAND_TWIST_HZ = (0.6, 2.4)
_HAND_SINES = 3
#: Frequencies (Hz) of the sweeps that turn the camera away from the board (``field_deg``), and
#: how hard they are pushed towards their extremes (``tanh(a s) / tanh(a)`` of a signal s).
HAND_OFFSET_HZ = (0.05, 0.22)
HAND_OFFSET_SATURATION = 3.5


@dataclass
class HandHeld:
    """The camera carried by hand in front of a board, as for a camera or camera–IMU calibration.

    The camera centre sweeps a cap around the board's centre (azimuth ±``view_deg``, elevation
    ±0.6 ``view_deg``, the distance over ``distance_m``), the optical axis points at a spot
    that wanders over the middle of the board (±``aim_m``), the camera rolls about it
    (±``roll_deg``), and the wrist adds quicker twists about all three camera axes
    (±``twist_deg``). Each is a sum of three sinusoids of random frequency (sweeps in
    :data:`HAND_SWEEP_HZ`, twists in :data:`HAND_TWIST_HZ`) and phase, so the rig turns smoothly
    about every axis by tens of degrees, at up to about 1.6–2 rad/s (median 0.65). World frame
    as the robot's (OptiTrack's, y up); the board faces +z.

    With a ``field_deg``, the hand also turns the camera away from the board, as one calibrating
    a camera does to bring the board to the image's edges and corners: the board's centre moves
    off the optical axis by up to the half field of view less the board's angular radius (a
    circle of ``board_radius_m`` around its centre, seen from the current distance) and
    ``margin_deg``, along the camera's x and y, so the whole board stays in view whatever the
    roll. The two offsets are slow sweeps pushed towards their extremes (a smooth saturation),
    so the board dwells at the edges and, when both peak, in the corners.

    Args:
        duration_s: length of the run.
        board_center_w: (3,) the board's centre, world metres.
        distance_m: (nearest, farthest) distance of the camera from the board's centre.
        seed: draws the frequencies and phases.
        field_deg: (x, y) half field of view the board may move in, degrees; (0, 0): the board
            stays near the optical axis.
        board_radius_m: radius of a circle around the board's centre holding the whole board.
        margin_deg: angle kept between that circle and the field's edge.
    """

    duration_s: float
    board_center_w: FloatArray
    distance_m: tuple[float, float] = (0.6, 1.5)
    seed: int = 0
    view_deg: float = 30.0
    roll_deg: float = 35.0
    twist_deg: float = 4.0
    aim_m: float = 0.03
    field_deg: tuple[float, float] = (0.0, 0.0)
    board_radius_m: float = 0.0
    margin_deg: float = 3.0

    def __post_init__(self) -> None:
        rng = np.random.default_rng(self.seed)
        self.frequencies_hz = np.concatenate(
            [
                rng.uniform(*HAND_SWEEP_HZ, (6, _HAND_SINES)),
                rng.uniform(*HAND_TWIST_HZ, (3, _HAND_SINES)),
            ]
        )
        self.phases = rng.uniform(0.0, 2 * np.pi, (9, _HAND_SINES))
        # drawn after the others, so a seed's other signals do not depend on the offsets
        self.offset_frequencies_hz = rng.uniform(*HAND_OFFSET_HZ, (2, _HAND_SINES))
        self.offset_phases = rng.uniform(0.0, 2 * np.pi, (2, _HAND_SINES))

    def _offsets(self, t_s: FloatArray, distance_m: FloatArray) -> FloatArray:
        """(N, 2) angles (rad) by which the camera turns about its y and x axes away from the
        board, within the field less the board's angular radius at ``distance_m`` (N,)."""
        arguments = (
            2 * np.pi * self.offset_frequencies_hz[None] * t_s[:, None, None]
            + self.offset_phases[None]
        )
        raw = np.sin(arguments).sum(axis=2) / _HAND_SINES
        shaped = np.tanh(HAND_OFFSET_SATURATION * raw) / np.tanh(HAND_OFFSET_SATURATION)
        board = np.arctan2(self.board_radius_m, distance_m)[:, None]
        reach = np.deg2rad(np.asarray(self.field_deg) - self.margin_deg)[None] - board
        return shaped * np.maximum(reach, 0.0)

    def _signals(self, t_s: FloatArray) -> FloatArray:
        """(N, 9) smooth signals in [-1, 1]: azimuth, elevation, distance, aim x, aim y, roll,
        twists about x, y, z."""
        arguments = 2 * np.pi * self.frequencies_hz[None] * t_s[:, None, None] + self.phases[None]
        return np.sin(arguments).sum(axis=2) / _HAND_SINES

    def pose(self, t_s: FloatArray) -> tuple[FloatArray, FloatArray]:
        t = np.asarray(t_s, dtype=float)
        sig = self._signals(t)
        azimuth = np.deg2rad(self.view_deg) * sig[:, 0]
        elevation = np.deg2rad(0.6 * self.view_deg) * sig[:, 1]
        near, far = self.distance_m
        distance = 0.5 * (near + far) + 0.5 * (far - near) * sig[:, 2]
        centre = np.asarray(self.board_center_w, dtype=float)
        p = centre + distance[:, None] * np.stack(
            [
                np.sin(azimuth) * np.cos(elevation),
                np.sin(elevation),
                np.cos(azimuth) * np.cos(elevation),
            ],
            axis=1,
        )
        aim = centre + self.aim_m * np.stack([sig[:, 3], sig[:, 4], np.zeros_like(t)], axis=1)
        forward = aim - p
        forward /= np.linalg.norm(forward, axis=1, keepdims=True)
        right = np.cross(forward, [0.0, 1.0, 0.0])
        right /= np.linalg.norm(right, axis=1, keepdims=True)
        down = np.cross(forward, right)
        r_look = np.stack([right, down, forward], axis=2)  # columns: the camera's axes
        roll = np.deg2rad(self.roll_deg) * sig[:, 5:6]
        twists = np.deg2rad(self.twist_deg) * sig[:, 6:9]
        r = r_look @ rotation_xyz(roll, "z")
        if any(self.field_deg):  # turned away from the board, in the rolled camera's axes
            r = r @ rotation_xyz(self._offsets(t, distance), "yx")
        return p, r @ rotation_xyz(twists, "xyz")


# --- the camera carried forward at walking speed ------------------------------------------------

#: The walker's step frequency (Hz) and the hand's sway about the camera's axes (degrees).
WALK_STEP_HZ = 1.9
WALK_SWAY_DEG = (1.2, 1.0, 0.8)


@dataclass
class HandCarriedForward:
    """A camera carried by hand at walking speed past a wall, with small turns and a last turn.

    The walker goes along world -z at ``speed_m_s`` (a surge at the step frequency on top) from
    the origin, the camera held sideways facing the wall at ``x = -distance_m`` (camera x along
    the walk, y
    down, z at the wall), so the walk moves the image sideways at ``speed_m_s / distance_m``
    rad/s: strong translation against small rotations. The hand bobs with each step (2 cm up
    and down, 1 cm sideways) and sways about the three camera axes by :data:`WALK_SWAY_DEG`
    at the step frequency and below; in the record's last second the camera turns by
    ``last_turn_deg`` about its y axis (a smooth step over 0.6 s, starting 0.9 s before the
    end), the only strong turn of the run.

    Args:
        speed_m_s: walking speed.
        duration_s: length of the run.
        distance_m: the camera's distance from the wall.
        seed: draws the sway's phases and amplitudes.
        height_m: the camera's height above the floor (world y).
        last_turn_deg: the last second's turn about the camera's y axis.
    """

    speed_m_s: float
    duration_s: float
    distance_m: float = 2.5
    seed: int = 0
    height_m: float = 1.4
    last_turn_deg: float = 25.0

    def __post_init__(self) -> None:
        rng = np.random.default_rng(self.seed)
        self.phases = rng.uniform(0.0, 2 * np.pi, (3, 3))
        self.sway_rad = np.deg2rad(WALK_SWAY_DEG) * rng.uniform(0.7, 1.3, 3)
        #: Camera axes in the world at rest: x along the walk (-z), y down, z at the wall (-x).
        self.at_rest: FloatArray = np.array([[0.0, 0.0, -1.0], [0.0, -1.0, 0.0], [-1.0, 0.0, 0.0]])

    def pose(self, t_s: FloatArray) -> tuple[FloatArray, FloatArray]:
        t = np.asarray(t_s, dtype=float)
        step = 2 * np.pi * WALK_STEP_HZ * t
        p = np.empty((t.shape[0], 3))
        p[:, 0] = 0.01 * np.sin(0.5 * step + self.phases[0, 0])
        p[:, 1] = self.height_m + 0.02 * np.sin(step + self.phases[0, 1])
        surge = 0.1 * self.speed_m_s / (2 * np.pi * WALK_STEP_HZ) * np.sin(step)
        p[:, 2] = -(self.speed_m_s * t + surge)
        # the sway: the step frequency, half of it, and a slow wander (0.3 Hz), per camera axis
        sway = np.stack(
            [
                self.sway_rad[k]
                * (
                    0.6 * np.sin(step + self.phases[k, 0])
                    + 0.5 * np.sin(0.5 * step + self.phases[k, 1])
                    + 0.8 * np.sin(2 * np.pi * 0.3 * t + self.phases[k, 2])
                )
                for k in range(3)
            ],
            axis=1,
        )
        ramp = np.clip((t - (self.duration_s - 0.9)) / 0.6, 0.0, 1.0)
        sway[:, 1] += np.deg2rad(self.last_turn_deg) * ramp * ramp * (3.0 - 2.0 * ramp)
        # pitch about x, yaw about y, roll about z, in the camera's axes (as the robot's)
        r = self.at_rest @ rotation_xyz(sway[:, [1, 0, 2]], "yxz")
        return p, r
