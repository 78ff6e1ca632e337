"""Emulate + record under load: do the recorder's queues hold the thesis's rates and more?

    .venv/bin/python bench/record_load.py [--seconds 60] [--profiles thesis,stress]

Per profile it starts the FOG and 3DM-GX1 emulators on ptys, a NatNet server on 127.0.0.1 and
Aravis's fake GigE Vision camera (1280×960 Mono8; the camera path the recorder really uses), then
runs ``lbds record`` as a separate process for the given time and prints, per device, what the
emulators sent and what the recording holds, the recorder-side losses from ``/diagnostics``
(which must be zero), the recorder's CPU share of one core and the write rate in MB/s.

Profiles: ``thesis`` (FOG 600 Hz, IMU 333 Hz, mocap 120 Hz, camera 15 fps) and ``stress`` (FOG
and IMU 1000 Hz, mocap 1000 Hz, camera 30 fps; the serial lines run at 460800 / 921600 baud since
115200 cannot carry 1000 frames a second).
"""

import argparse
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader

from lbds.acquire.natnet_server import NatNetServer
from lbds.acquire.rig import Rig, save_rig
from lbds.acquire.serial_emulators import FogEmulator, Gx1Emulator
from lbds.acquire.virtual_rig.clocks import Latency, draw_clock
from lbds.acquire.virtual_rig.motion import WalkingRobot
from lbds.acquire.virtual_rig.sensors import (
    FogModel,
    Gx1Model,
    MocapModel,
    simulate_fog,
    simulate_gx1,
    simulate_mocap,
)


@dataclass(frozen=True)
class Profile:
    fog_hz: float
    fog_baud: int
    imu_hz: float
    imu_baud: int
    mocap_hz: float
    camera_fps: float


PROFILES = {
    "thesis": Profile(600.0, 115200, 1 / 0.003, 115200, 120.0, 15.0),
    "stress": Profile(1000.0, 460800, 1000.0, 921600, 1000.0, 30.0),
}


def start_fake_camera() -> subprocess.Popen[bytes]:
    import gi

    gi.require_version("Aravis", "0.8")
    from gi.repository import Aravis, GLib

    binary = shutil.which("arv-fake-gv-camera-0.8")
    if binary is None:
        sys.exit("arv-fake-gv-camera-0.8 not found: run ./setup.sh (Debian aravis-tools)")
    process = subprocess.Popen(
        [binary, "-i", "127.0.0.1", "-s", "BENCH"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        try:
            Aravis.Camera.new("127.0.0.1")
            return process
        except GLib.Error:
            time.sleep(0.1)
    process.kill()
    sys.exit("arv-fake-gv-camera-0.8 did not answer on 127.0.0.1")


def run_profile(name: str, profile: Profile, seconds: float, folder: Path) -> None:
    rng = np.random.default_rng(1)
    motion = WalkingRobot(0.22, seconds + 15.0, seed=1)
    clock = draw_clock(rng, device_time_at_origin_s=50.0, drift_ppm=20)
    latency = Latency(min_s=0.0, jitter_s=0.0)
    fog = simulate_fog(motion, clock, latency, rng, model=FogModel(rate_hz=profile.fog_hz))
    imu = simulate_gx1(motion, clock, latency, rng, model=Gx1Model(period_s=1 / profile.imu_hz))
    mocap_model = MocapModel(rate_hz=profile.mocap_hz, loss=0.0)
    mocap, _ = simulate_mocap(motion, clock, latency, rng, model=mocap_model)
    emulators = {
        "fog": FogEmulator(fog, baud=profile.fog_baud),
        "imu": Gx1Emulator(imu, model=Gx1Model(period_s=1 / profile.imu_hz), baud=profile.imu_baud),
    }
    ports = {key: emulator.start() for key, emulator in emulators.items()}
    server = NatNetServer(mocap, model=mocap_model, command_port=0, data_port=0).start()
    camera = start_fake_camera()
    rig = Rig(
        f"bench {name}",
        {
            "fog": {"backend": "fog_vg941", "port": ports["fog"], "baud": profile.fog_baud},
            "imu": {"backend": "gx1", "port": ports["imu"], "baud": profile.imu_baud},
            "mocap": {
                "backend": "natnet",
                "server": "127.0.0.1",
                "local": "127.0.0.1",
                "command_port": server.command_port,
                "data_port": server.data_port,
                "multicast": None,
            },
            "camera": {
                "backend": "aravis",
                "device": "127.0.0.1",
                "pixel_format": "Mono8",
                "roi": [0, 0, 1280, 960],
                "frame_rate_hz": profile.camera_fps,
                "exposure_s": 0.01,
            },
        },
    )
    rig_file, out = folder / f"{name}.yaml", folder / f"{name}.mcap"
    save_rig(rig, rig_file)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.monotonic()
    lbds = str(Path(sys.executable).with_name("lbds"))
    subprocess.run(
        [lbds, "record", "--rig", str(rig_file), "--out", str(out), "--duration", str(seconds)],
        check=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    wall = time.monotonic() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    sent = {
        "fog": emulators["fog"].sent,
        "imu": emulators["imu"].sent,
        "mocap": server.sent,
        "camera": -1,
    }
    for emulator in emulators.values():
        emulator.stop()
    server.stop()
    camera.kill()
    camera.wait()

    counts: dict[str, int] = {}
    dropped: dict[str, int] = {}
    lost: dict[str, int] = {}
    with AnyReader([out]) as reader:
        for connection, _, raw in reader.messages():
            counts[connection.topic] = counts.get(connection.topic, 0) + 1
            if connection.topic == "/diagnostics":
                for status in reader.deserialize(raw, connection.msgtype).status:
                    values = {kv.key: kv.value for kv in status.values}
                    device = status.name.removeprefix("lbds/")
                    dropped[device] = int(values["recorder_dropped"])
                    lost[device] = int(values["device_lost"])
    topic = {
        "fog": "/fog",
        "imu": "/imu/raw",
        "mocap": "/mocap/frame",
        "camera": "/camera/image_raw",
    }
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    size_mb = out.stat().st_size / 1e6
    print(f"\nprofile {name}: {seconds:.0f} s recorded ({wall:.1f} s with start-up)")
    print("(sent: until the emulators stopped, after the recorder had closed its devices)")
    print(f"{'device':<8}{'sent':>10}{'written':>10}{'written Hz':>12}{'device lost':>13}"
          f"{'recorder lost':>15}")  # fmt: skip
    for device, name_topic in topic.items():
        written = counts.get(name_topic, 0)
        shown = "n/a" if sent[device] < 0 else str(sent[device])
        print(
            f"{device:<8}{shown:>10}{written:>10}{written / seconds:>12.1f}"
            f"{lost.get(device, 0):>13}{dropped.get(device, 0):>15}"
        )
    print(
        f"recorder CPU: {100 * cpu / wall:.0f} % of one core; file {size_mb:.0f} MB, "
        f"{size_mb / wall:.1f} MB/s; recorder-side losses in total: {sum(dropped.values())}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--profiles", default="thesis,stress")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        for name in args.profiles.split(","):
            run_profile(name, PROFILES[name], args.seconds, Path(folder))


if __name__ == "__main__":
    main()
