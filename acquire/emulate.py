"""``lbds emulate``: the virtual rig's devices on real transports, for ``lbds record``.

A FOG and a 3DM-GX1 on pseudo-terminals, a Motive server speaking NatNet on 127.0.0.1 and a
camera serving the rendered frames over TCP, all fed by one virtual run and paced in real time.
:func:`start_emulation` also returns the rig that points ``lbds record`` at them.

Each device starts its stream when a reader first connects (as a real device streams from
power-up, before anyone listens); frames the NatNet server drops on purpose are its ``dropped``.
"""

import logging
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from lbds.acquire.natnet_server import NatNetServer
from lbds.acquire.rig import Rig
from lbds.acquire.serial_emulators import FogEmulator, Gx1Emulator
from lbds.acquire.virtual_camera import VirtualCameraServer
from lbds.acquire.virtual_rig.records import calibration_record
from lbds.acquire.virtual_rig.runs import build_robot_run
from lbds.acquire.virtual_rig.scenarios import RobotScenario, Scenario
from lbds.acquire.virtual_rig.sensors import Gx1Model, MocapModel
from lbds.schemas.errors import ConfigError

log = logging.getLogger(__name__)

#: Frames the virtual camera renders ahead before the emulation counts as started (about 4 s at
#: 15 fps, 80 MB): on 2 cores the recorder and the renderer share the CPU, and this buffer absorbs
#: the moments the renderer falls behind. Once the recorder's adaptive exposure sets the
#: exposure, the camera renders only :data:`CONTROL_AHEAD_FRAMES` ahead (its control latency) and
#: renders this buffer again as it comes due (``lbds.acquire.virtual_camera_server``).
PREFETCH_FRAMES = 64
CONTROL_AHEAD_FRAMES = 4
LATE_LIMIT_S = 2.0


@dataclass
class Emulation:
    """Running emulators and the rig file that reaches them."""

    rig: Rig
    fog: FogEmulator
    imu: Gx1Emulator
    mocap: NatNetServer
    camera: VirtualCameraServer

    def counts(self) -> dict[str, dict[str, int]]:
        """What each emulator sent and dropped on purpose so far."""
        return {
            "fog": {"sent": self.fog.sent, "dropped": self.fog.dropped},
            "imu": {"sent": self.imu.sent, "dropped": 0},
            "mocap": {"sent": self.mocap.sent, "dropped": self.mocap.dropped},
            "camera": {"sent": len(self.camera.sent), "dropped": self.camera.dropped},
        }

    @property
    def finished(self) -> bool:
        """Every stream has run out of samples."""
        return bool(
            self.fog.finished.is_set()
            and self.imu.finished.is_set()
            and self.mocap.done
            and self.camera.finished
        )

    def stop(self) -> None:
        for part in (self.camera, self.mocap, self.imu, self.fog):
            part.stop()


def _link(folder: Path | None, name: str) -> str | None:
    return None if folder is None else str(folder / name)


def start_emulation(
    scenario: Scenario,
    *,
    seed: int = 0,
    natnet_ports: tuple[int, int] = (1510, 1511),
    render_workers: int = 2,
    prefetch: int = PREFETCH_FRAMES,
    links: Path | None = None,
) -> Emulation:
    """Start every device of a SensoRHex scenario; returns once all listen.

    Args:
        scenario: a ``sensorhex-*`` scenario (its ``mocap_loss`` is the server's loss).
        natnet_ports: Motive's command and data ports (0, 0 picks free ones).
        render_workers: processes rendering camera frames ahead of time.
        prefetch: frames the camera renders before it counts as started (the start-up buffer).
        links: a folder where the FOG's and the IMU's ports also appear as ``fog`` and ``imu``
            (symbolic links, as udev names USB adapters); the rig then names those, so that
            the emulators can be replugged (``PtyEmulator.replug``).
    """
    if not isinstance(scenario, RobotScenario):
        raise ConfigError(
            f"lbds emulate runs the SensoRHex rig; {scenario.name} is a rail set, which has no "
            "FOG, IMU or mocap (use lbds simulate for it)"
        )
    run = build_robot_run(replace(scenario, mocap_loss=0.0), seed)  # the server drops frames
    gx1 = Gx1Model()
    fog = FogEmulator(run.streams["fog"], seed=seed, link=_link(links, "fog"))
    imu = Gx1Emulator(run.streams["imu"], model=gx1, seed=seed, link=_link(links, "imu"))
    mocap = NatNetServer(
        run.streams["mocap"],
        model=MocapModel(),
        loss=scenario.mocap_loss,
        seed=seed,
        address="127.0.0.1",
        command_port=natnet_ports[0],
        data_port=natnet_ports[1],
    )
    camera = VirtualCameraServer(
        run, workers=render_workers, prefetch=prefetch, refresh_ahead=CONTROL_AHEAD_FRAMES
    )
    # Deliver a frame late rather than drop it when this process is busy (the demo runs the
    # recorder in it too): lateness only adds host-side latency, which sync's envelope fits ignore.
    camera.late_limit_s = LATE_LIMIT_S
    started: list[Any] = []
    try:
        fog_port = fog.start()
        started.append(fog)
        imu_port = imu.start()
        started.append(imu)
        mocap.start()
        started.append(mocap)
        camera.start()
        started.append(camera)
        camera.wait_prefetched(120.0)  # a few seconds of frames ready before anyone reads
    except OSError as err:
        for part in started:
            part.stop()
        raise ConfigError(f"cannot start the emulators: {err}") from err
    rig = Rig(
        name=f"emulated {scenario.name} (seed {seed})",
        devices={
            "fog": {"backend": "fog_vg941", "port": fog_port, "baud": fog.baud},
            "imu": {"backend": "gx1", "port": imu_port, "baud": imu.baud},
            "mocap": {
                "backend": "natnet",
                "server": "127.0.0.1",
                "local": "127.0.0.1",
                "command_port": mocap.command_port,
                "data_port": mocap.data_port,
                "multicast": None,
            },
            "camera": {
                "backend": "virtual_camera",
                "address": "127.0.0.1",
                "port": camera.port,
                "exposure_range_s": list(camera.exposure_range_s),
                "gain_range_db": list(camera.gain_range_db),
            },
        },
        calibration=calibration_record(scenario, run.scene),
    )
    log.info("emulating %s: %s", scenario.name, rig.devices)
    return Emulation(rig, fog, imu, mocap, camera)
