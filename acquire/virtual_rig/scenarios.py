"""The scenarios of the virtual rig: the thesis's rail sets and robot runs.

* ``Sp02 … Sp13``: the 1-D rail of §4.2 / Table 4.1, the camera translating sideways in front of a
  plate at 2…13 cm/s, 100 ms exposure, triggered every 2 cm: 15 blurred frames, and a sharp
  reference frame at each trigger position from a stop-and-go pass before. The plate distance
  gives the table's 10 px of blur per cm/s.
* ``zoom``: §4.3, the camera turned to face along the rail and moving towards the pattern at
  13 cm/s, so blur grows from the image centre outwards.
* ``sensorhex-08 … sensorhex-48``: §4.4 / Table 4.3, the camera on the walking robot facing a wall
  with the pattern, with FOG, IMU and OptiTrack.
* ``calib-checkerboard``: the rig moved by hand in front of a checkerboard (camera and
  camera–gyro calibration), with FOG, IMU and OptiTrack.
* ``handheld-forward``: the rig carried by hand at walking speed past a wall it faces, with small
  turns and one strong turn in the record's last second: translation that a rotation-only image
  model takes for a steady turn (a sync's hard case, as on a drone's or a walker's clip).

Every scenario runs on one physical rig (:class:`RigModel`): its lens (``lens``), its rolling
shutter (``readout_s``) and how far the gyros' mounting is off the drawing
(``mounting_error_deg``, drawn from ``rig_seed``), the arguments of :func:`scenario`. The defaults
are the thesis's rig: a distortion-free global-shutter camera with the gyros mounted as drawn.

Lenses (``lens``):

* ``pinhole``: the thesis's Flea2 with its 8 mm lens as an ideal pinhole, ``f`` = 8 / 0.00465 px.
* ``radtan``: the same 8 mm lens with the barrel distortion of a real machine-vision lens
  (OpenCV ``k1 k2 p1 p2 k3`` = :data:`RADTAN_DISTORTION`: the image corners move 41 px inwards,
  the decentring terms move them by under a pixel).
* ``fisheye``: an equidistant (Kannala–Brandt) M12 fisheye of 2.98 mm on the same sensor,
  ``f`` = :data:`FISHEYE_FOCAL_PX` px (a 145° diagonal, 115° horizontal field of view), ``k1…k4``
  = :data:`FISHEYE_DISTORTION`, of the size Kalibr's ``equidistant`` and ``cv2.fisheye``
  calibrations of such lenses give (``|k1|`` ~ 1e-2, ``k2…k4`` ~ 1e-3).
"""

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from lbds.schemas.camera import Camera
from lbds.schemas.errors import ConfigError

#: Flea2 pixels are 4.65 µm; with the 8 mm lens the focal length is 8 / 0.00465 px (§4.2).
FOCAL_PX = 8.0 / 0.00465
CAMERA_MODES = {"1280x960": (1280, 960), "1024x768": (1024, 768)}
SCENES = ("checkerboard", "pebble", "prismatic", "office")
LENSES = ("pinhole", "radtan", "fisheye")
#: The 8 mm lens's radial-tangential distortion, OpenCV order ``k1 k2 p1 p2 k3``.
RADTAN_DISTORTION = (-0.25, 0.07, 4e-4, -3e-4, 0.0)
#: The fisheye's focal length in Flea2 pixels (2.98 mm / 4.65 µm) and ``k1 k2 k3 k4``.
FISHEYE_FOCAL_PX = 640.0
FISHEYE_DISTORTION = (-0.0125, 0.0040, -0.0020, 0.0002)
#: Largest ``readout_s`` (a frame read out for longer than a 15 fps frame period cannot stream)
#: and ``mounting_error_deg``.
MAX_READOUT_S = 0.066
MAX_MOUNTING_ERROR_DEG = 20.0


@dataclass(frozen=True)
class CameraModel:
    """The virtual Flea2 (§4.2, Table 4.2), seen through a GenICam driver."""

    width: int = 1280
    height: int = 960
    focal_px: float = FOCAL_PX
    exposure_s: float = 0.030
    nominal_fps: float = 15.0
    true_fps: float = 15.0
    exposure_delay_s: float = 0.003  # exposure starts this long after the camera's timestamp
    transfer_s: float = 0.028  # end of exposure → buffer complete on the host
    tick_hz: int = 1_000_000_000
    gain_db: float = 0.0
    electrons_at_white: float = 9000.0
    triggered: bool = False
    pixel_format: str = "Mono8"
    #: The exposure at which white collects ``electrons_at_white`` (the scene's lighting); 0:
    #: the thesis's, 100 ms on the rail and 30 ms on the robot.
    reference_exposure_s: float = 0.0
    lens: str = "pinhole"
    #: Time to read out the whole frame (rolling shutter), seconds; 0 is a global shutter.
    readout_s: float = 0.0

    @property
    def camera_matrix(self) -> NDArray[np.float64]:
        """The nominal K (3, 3) of the thesis's camera, principal point at the image centre."""
        return self._matrix(self.focal_px)

    def _matrix(self, focal_px: float) -> NDArray[np.float64]:
        return np.array(
            [
                [focal_px, 0.0, (self.width - 1) / 2],
                [0.0, focal_px, (self.height - 1) / 2],
                [0.0, 0.0, 1.0],
            ]
        )

    @property
    def line_delay_s(self) -> float:
        """Delay from one row's exposure start to the next's, seconds."""
        return self.readout_s / self.height

    @property
    def image_size(self) -> tuple[int, int]:
        return self.width, self.height

    def nominal_camera(self) -> Camera:
        """The camera as a rig file states it before calibration: the thesis's pinhole."""
        return Camera.pinhole(self.camera_matrix, self.image_size)

    def true_camera(self) -> Camera:
        """The camera the rig really has: its lens (see the module docstring) and shutter."""
        if self.lens == "pinhole":
            camera = self.nominal_camera()
        elif self.lens == "radtan":
            camera = Camera(self.camera_matrix, np.array(RADTAN_DISTORTION), "radtan")
        elif self.lens == "fisheye":
            matrix = self._matrix(FISHEYE_FOCAL_PX)
            camera = Camera(matrix, np.array(FISHEYE_DISTORTION), "fisheye")
        else:
            raise ConfigError(f"unknown lens {self.lens!r}; choose one of: {', '.join(LENSES)}")
        return replace(camera, image_size=self.image_size, line_delay_s=self.line_delay_s)


@dataclass(frozen=True)
class RigModel:
    """What one physical rig is, beyond its camera: how its gyros are mounted.

    Attributes:
        mounting_error_deg: angle between the true and the drawn (nominal) FOG and IMU mountings.
        rig_seed: draws the error's axes (one for the FOG, one for the IMU): the same seed is
            the same rig, whatever the run's seed.
    """

    mounting_error_deg: float = 0.0
    rig_seed: int = 0


@dataclass(frozen=True)
class RailScenario:
    """A rail set: one speed, 15 trigger positions 2 cm apart (Table 4.1)."""

    name: str
    speed_m_s: float
    zoom: bool = False
    frames: int = 15
    trigger_spacing_m: float = 0.02
    run_up_m: float = 0.03
    #: Plate distance: f · v · T / Z = 10 px per cm/s at 100 ms (Table 4.1).
    distance_m: float = FOCAL_PX * 1e-4
    scene: str = "checkerboard"
    camera: CameraModel = CameraModel(exposure_s=0.100, triggered=True, nominal_fps=0.0)
    rig: RigModel = RigModel()

    @property
    def blur_px(self) -> float:
        """Nominal blur length of the moving frames (Table 4.1), for a sideways rail set."""
        return self.speed_m_s * self.camera.exposure_s * self.camera.focal_px / self.distance_m


#: The free-running camera's true rate: 0.13 % slow of its nominal 15 fps, which over a 40 s run
#: drifts by 50 ms if one trusted the nominal rate. The thesis's own case, 14 fps where 15 were
#: configured (§4.5.3), is ``true_fps=14``.
THESIS_LIKE_TRUE_FPS = 14.98


@dataclass(frozen=True)
class RobotScenario:
    """A SensoRHex run at one mean speed for the duration of Table 4.3."""

    name: str
    speed_m_s: float
    duration_s: float
    scene: str = "checkerboard"
    #: Distance from the camera to the wall at the end of the run.
    final_distance_m: float = 1.2
    camera: CameraModel = CameraModel(true_fps=THESIS_LIKE_TRUE_FPS)
    mocap_loss: float = 0.10
    rig: RigModel = RigModel()


@dataclass(frozen=True)
class CalibScenario(RobotScenario):
    """The rig moved by hand in front of a checkerboard, with FOG, IMU and OptiTrack.

    A robot-like run (its sensors are the robot's), so everything that handles a SensoRHex run
    handles it. The board has ``board_corners`` (COLS, ROWS) inner corners of ``square_m`` and a
    white margin of one square; the hand keeps it ``distance_m`` away (``fisheye_distance_m``
    for the fisheye; for a narrow lens farther, so the board stays in view) and turns the camera
    to bring the whole board to every part of the image, edges and corners included (see
    :func:`lbds.acquire.virtual_rig.motion.HandHeld`). A short exposure under bright light keeps
    the corners sharp.
    """

    board_corners: tuple[int, int] = (9, 6)
    square_m: float = 0.08
    distance_m: tuple[float, float] = (0.6, 1.5)
    #: ``distance_m`` for the fisheye: farther out, where the board is small enough in its wide
    #: view to be brought to the image's corners whole (as one calibrating a fisheye does).
    fisheye_distance_m: tuple[float, float] = (0.6, 2.0)
    camera: CameraModel = CameraModel(
        true_fps=THESIS_LIKE_TRUE_FPS, exposure_s=0.003, reference_exposure_s=0.003
    )

    @property
    def target_spec(self) -> str:
        """The board as ``lbds calibrate`` names it (cv2.findChessboardCornersSB's corners)."""
        cols, rows = self.board_corners
        return f"checkerboard:{cols}x{rows}:{self.square_m:g}"


@dataclass(frozen=True)
class HandheldScenario(RobotScenario):
    """The rig carried by hand at walking speed past a wall (``distance_m`` away) that it faces.

    Its sensors are the robot's (FOG, IMU, OptiTrack), so everything that handles a SensoRHex
    run handles it; the motion is :class:`lbds.acquire.virtual_rig.motion.HandCarriedForward`:
    ``speed_m_s / distance_m`` rad/s of sideways image motion from the walk against sways of a
    degree, and a turn of ``last_turn_deg`` in the last second. A short exposure, as daylight
    and a hand-held camera give.
    """

    distance_m: float = 2.5
    last_turn_deg: float = 25.0
    scene: str = "pebble"
    camera: CameraModel = CameraModel(
        true_fps=THESIS_LIKE_TRUE_FPS, exposure_s=0.008, reference_exposure_s=0.008
    )


Scenario = RailScenario | RobotScenario

_RAIL_SPEEDS_CM_S = (2, 3, 5, 6, 7, 9, 11, 13)
_ROBOT_RUNS = ((8, 39.0), (12, 38.0), (16, 37.0), (22, 33.0), (35, 28.0), (48, 17.0))

SCENARIOS: dict[str, Scenario] = {
    **{f"Sp{v:02d}": RailScenario(f"Sp{v:02d}", v / 100) for v in _RAIL_SPEEDS_CM_S},
    "zoom": RailScenario("zoom", 0.13, zoom=True, distance_m=0.62),
    **{
        f"sensorhex-{v:02d}": RobotScenario(f"sensorhex-{v:02d}", v / 100, d)
        for v, d in _ROBOT_RUNS
    },
    "calib-checkerboard": CalibScenario("calib-checkerboard", 0.0, 60.0, mocap_loss=0.02),
    "handheld-forward": HandheldScenario("handheld-forward", 1.3, 10.0, mocap_loss=0.02),
}


def scenario(
    name: str,
    *,
    scene: str | None = None,
    duration_s: float | None = None,
    camera_mode: str | None = None,
    true_fps: float | None = None,
    mocap_loss: float | None = None,
    lens: str | None = None,
    readout_s: float | None = None,
    mounting_error_deg: float | None = None,
    rig_seed: int | None = None,
) -> Scenario:
    """Look up a scenario and apply the overrides given, checking each.

    Raises:
        ConfigError: an unknown name, or an override out of range or for another kind of
            scenario; its ``parameter`` names the argument (``duration_s``, ``true_fps``, …).
    """
    if name not in SCENARIOS:
        raise ConfigError(f"unknown scenario {name!r}; choose one of: {', '.join(SCENARIOS)}")
    chosen = _with_rig(SCENARIOS[name], lens, readout_s, mounting_error_deg, rig_seed)
    if scene is not None:
        if scene not in SCENES:
            raise ConfigError(f"unknown scene {scene!r}; choose one of: {', '.join(SCENES)}")
        chosen = replace(chosen, scene=scene)
    camera = chosen.camera
    if camera_mode is not None:
        if camera_mode not in CAMERA_MODES:
            raise ConfigError(f"unknown camera mode {camera_mode!r}; use 1280x960 or 1024x768")
        width, height = CAMERA_MODES[camera_mode]
        camera = replace(camera, width=width, height=height)
    if isinstance(chosen, RailScenario):
        for parameter, value in (("duration_s", duration_s), ("true_fps", true_fps)):
            if value is not None:
                raise ConfigError(
                    f"{parameter} applies to sensorhex scenarios; a rail set is triggered by "
                    "position and lasts as long as its trigger programme",
                    parameter=parameter,
                )
        if mocap_loss is not None:
            raise ConfigError(
                "mocap_loss applies to sensorhex scenarios (the rail has no mocap)",
                parameter="mocap_loss",
            )
        return replace(chosen, camera=camera)
    if duration_s is not None:
        if not 1.0 <= duration_s <= 600.0:
            raise ConfigError(
                f"duration_s={duration_s}: give 1 to 600 seconds", parameter="duration_s"
            )
        chosen = replace(chosen, duration_s=duration_s)
    if true_fps is not None:
        if not 1.0 <= true_fps <= 60.0:
            raise ConfigError(
                f"true_fps={true_fps}: give 1 to 60 frames per second", parameter="true_fps"
            )
        camera = replace(camera, true_fps=true_fps)
    if mocap_loss is not None:
        if not 0.0 <= mocap_loss < 0.9:
            raise ConfigError(
                f"mocap_loss={mocap_loss}: give a fraction in [0, 0.9)", parameter="mocap_loss"
            )
        chosen = replace(chosen, mocap_loss=mocap_loss)
    return replace(chosen, camera=camera)


def _with_rig(
    chosen: Scenario,
    lens: str | None,
    readout_s: float | None,
    mounting_error_deg: float | None,
    rig_seed: int | None,
) -> Scenario:
    """The scenario on the rig the options describe (lens, shutter, mounting)."""
    camera, rig = chosen.camera, chosen.rig
    if lens is not None:
        if lens not in LENSES:
            raise ConfigError(f"unknown lens {lens!r}; choose one of: {', '.join(LENSES)}")
        camera = replace(camera, lens=lens)
    if readout_s is not None:
        if not (np.isfinite(readout_s) and 0.0 <= readout_s <= MAX_READOUT_S):
            raise ConfigError(
                f"readout_s={readout_s}: give 0 to {MAX_READOUT_S} seconds", parameter="readout_s"
            )
        camera = replace(camera, readout_s=float(readout_s))
    if mounting_error_deg is not None:
        if not (
            np.isfinite(mounting_error_deg) and 0 <= mounting_error_deg <= MAX_MOUNTING_ERROR_DEG
        ):
            raise ConfigError(
                f"mounting_error_deg={mounting_error_deg}: give 0 to {MAX_MOUNTING_ERROR_DEG} "
                "degrees",
                parameter="mounting_error_deg",
            )
        rig = replace(rig, mounting_error_deg=float(mounting_error_deg))
    if rig_seed is not None:
        if not 0 <= rig_seed <= 2**32 - 1:
            raise ConfigError(f"rig_seed={rig_seed}: give 0 … 2³²−1", parameter="rig_seed")
        rig = replace(rig, rig_seed=int(rig_seed))
    return replace(chosen, camera=camera, rig=rig)
