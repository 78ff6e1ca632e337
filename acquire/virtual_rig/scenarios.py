"""The scenarios of the virtual rig: the thesis's rail sets and robot runs.

* ``Sp02 … Sp13``: the 1-D rail of §4.2 / Table 4.1, the camera translating sideways in front of a
  plate at 2…13 cm/s, 100 ms exposure, triggered every 2 cm: 15 blurred frames, and a sharp
  reference frame at each trigger position from a stop-and-go pass before. The plate distance
  gives the table's 10 px of blur per cm/s.
* ``zoom``: §4.3, the camera turned to face along the rail and moving towards the pattern at
  13 cm/s, so blur grows from the image centre outwards.
* ``sensorhex-08 … sensorhex-48``: §4.4 / Table 4.3, the camera on the walking robot facing a wall
  with the pattern, with FOG, IMU and OptiTrack.
"""

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from lbds.schemas.errors import ConfigError

#: Flea2 pixels are 4.65 µm; with the 8 mm lens the focal length is 8 / 0.00465 px (§4.2).
FOCAL_PX = 8.0 / 0.00465
CAMERA_MODES = {"1280x960": (1280, 960), "1024x768": (1024, 768)}
SCENES = ("checkerboard", "pebble", "prismatic", "office")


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

    @property
    def camera_matrix(self) -> NDArray[np.float64]:
        """K (3, 3), principal point at the image centre."""
        return np.array(
            [
                [self.focal_px, 0.0, (self.width - 1) / 2],
                [0.0, self.focal_px, (self.height - 1) / 2],
                [0.0, 0.0, 1.0],
            ]
        )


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

    @property
    def blur_px(self) -> float:
        """Nominal blur length of the moving frames (Table 4.1), for a sideways rail set."""
        return self.speed_m_s * self.camera.exposure_s * self.camera.focal_px / self.distance_m


#: The free-running camera's true rate: 0.13 % slow of its nominal 15 fps, which over a 40 s run
#: drifts by 50 ms if one trusted the nominal rate. The thesis's own case, 14 fps where 15 were
#: configured (§4.5.3), is ``--true-fps 14``.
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
}


def scenario(
    name: str,
    *,
    scene: str | None = None,
    duration_s: float | None = None,
    camera_mode: str | None = None,
    true_fps: float | None = None,
    mocap_loss: float | None = None,
) -> Scenario:
    """Look up a scenario and apply the command line's overrides, checking each."""
    if name not in SCENARIOS:
        raise ConfigError(f"unknown scenario {name!r}; choose one of: {', '.join(SCENARIOS)}")
    chosen = SCENARIOS[name]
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
        for option, value in (("--duration", duration_s), ("--true-fps", true_fps)):
            if value is not None:
                raise ConfigError(
                    f"{option} applies to sensorhex scenarios; a rail set is triggered by "
                    "position and lasts as long as its trigger programme"
                )
        if mocap_loss is not None:
            raise ConfigError("--mocap-loss applies to sensorhex scenarios (the rail has no mocap)")
        return replace(chosen, camera=camera)
    if duration_s is not None:
        if not 1.0 <= duration_s <= 600.0:
            raise ConfigError(f"--duration {duration_s}: give 1 to 600 seconds")
        chosen = replace(chosen, duration_s=duration_s)
    if true_fps is not None:
        if not 1.0 <= true_fps <= 60.0:
            raise ConfigError(f"--true-fps {true_fps}: give 1 to 60 frames per second")
        camera = replace(camera, true_fps=true_fps)
    if mocap_loss is not None:
        if not 0.0 <= mocap_loss < 0.9:
            raise ConfigError(f"--mocap-loss {mocap_loss}: give a fraction in [0, 0.9)")
        chosen = replace(chosen, mocap_loss=mocap_loss)
    return replace(chosen, camera=camera)
