"""Emulate + record under load: does the recorder hold the thesis's rates and more, losing nothing?

    .venv/bin/python bench/record_load.py [--seconds 60] [--profiles thesis,stress,2x]
    .venv/bin/python bench/record_load.py --profiles soak [--duration 600]
    .venv/bin/python bench/record_load.py --profiles 2x --knee-seconds 20

Per profile it starts the FOG and 3DM-GX1 emulators on ptys, a NatNet server on 127.0.0.1 and
Aravis's fake GigE Vision camera (1280×960 Mono8; the camera path the recorder really uses), then
runs ``lbds record`` as a separate process for the given time and prints, per device, what the
emulators sent, what the recording holds, and where every missing frame was lost:

* ``device lost``: the device's (or its link's) own losses: sequence gaps that no host-side drop
  explains (the emulators lose nothing here, so anything in this column is a misbooking);
* ``recorder lost``: frames the emulators sent and the recording lacks, less the device's: what
  reached the host and was dropped because the recorder did not take it in time, i.e. samples
  its queue refused, datagrams the kernel dropped from a full socket buffer
  (SO_RXQ_OVFL, from ``/diagnostics``), serial driver overruns (TIOCGICOUNT) and, since ptys
  expose no overrun counter, the frames the pty could not buffer (the emulator counts them:
  ``overflowed``; the FOG's counter gaps they leave move from ``device lost`` to here). The
  fake camera skips no frame ids, so on 127.0.0.1 its frame-id gaps and incomplete frames are
  packets lost in the host: booked here too. (The host's UDP RcvbufErrors are no measure of the
  camera: they grew by about 13 000 a second at 15 fps with no frame lost, as if Aravis, run as
  root, read the stream through a packet socket beside a UDP socket it never reads.)

It also prints the recorder's CPU share of one core, its peak resident memory, the write rate
and the recorder's exit status (``lbds record`` fails when the recorder lost anything). When a
profile loses, the bench looks for the knee: it reruns the profile's rates scaled down in steps
(``--knee-seconds`` each, from the ``stress`` rates up) and prints per device the highest rate
held without loss and the lowest that lost.

Profiles: ``thesis`` (FOG 600 Hz, IMU 333 Hz, mocap 120 Hz, camera 15 fps), ``stress`` (FOG, IMU
and mocap 1000 Hz, camera 30 fps), ``2x`` and ``4x`` (every stress rate doubled, quadrupled) and
``soak`` (thesis rates for ``--duration`` seconds, 600 by default: the recorder's resident memory
sampled every 10 s, its value after the first minute against the last one; PASS within 10 %).
Serial lines run at the lowest standard rate that carries the profile's frames (115200 cannot
carry 1000 a second).
"""

import argparse
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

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

DEVICES = ("fog", "imu", "mocap", "camera")
BAUDS = (115200, 230400, 460800, 921600, 1_000_000, 1_500_000, 2_000_000)
FOG_FRAME_BITS = 17 * 10
IMU_FRAME_BITS = 23 * 10
RSS_EVERY_S = 10.0
SOAK_TOLERANCE = 0.10


@dataclass(frozen=True)
class Profile:
    fog_hz: float
    imu_hz: float
    mocap_hz: float
    camera_fps: float

    def scaled(self, factor: float) -> "Profile":
        return Profile(*(factor * rate for rate in self.rates()))

    def rates(self) -> tuple[float, float, float, float]:
        return (self.fog_hz, self.imu_hz, self.mocap_hz, self.camera_fps)

    def rate(self, device: str) -> float:
        return self.rates()[DEVICES.index(device)]


THESIS = Profile(600.0, 1 / 0.003, 120.0, 15.0)
STRESS = Profile(1000.0, 1000.0, 1000.0, 30.0)
PROFILES = {
    "thesis": THESIS,
    "stress": STRESS,
    "2x": STRESS.scaled(2.0),
    "4x": STRESS.scaled(4.0),
    "soak": THESIS,
}


def baud_for(frames_per_s: float, bits_per_frame: int, *, least: int = 115200) -> int:
    """The lowest standard line rate that carries the frames with 10 % to spare."""
    need = 1.1 * frames_per_s * bits_per_frame
    return next((b for b in BAUDS if b >= max(need, least)), BAUDS[-1])


def rss_bytes(pid: int) -> int:
    """Resident memory of a process (VmRSS), 0 once it has gone."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return 0
    match = re.search(r"^VmRSS:\s+(\d+) kB", status, re.MULTILINE)
    return int(match.group(1)) * 1024 if match else 0


STEADY_FROM_S = 10.0  # the recorder's and its reading processes' start-up is over by then


def tree_cpu_s(pid: int) -> float:
    """CPU seconds so far of a process and every descendant still running (from /proc)."""
    tick = os.sysconf("SC_CLK_TCK")
    children: dict[int, list[int]] = {}
    times: dict[int, float] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        child = int(stat.parent.name)
        children.setdefault(int(fields[1]), []).append(child)
        times[child] = (int(fields[11]) + int(fields[12])) / tick
    total, todo = 0.0, [pid]
    while todo:
        current = todo.pop()
        total += times.get(current, 0.0)
        todo += children.get(current, [])
    return total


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


@dataclass
class Result:
    """One run of a profile: per device what was sent, written and lost where."""

    name: str
    profile: Profile
    seconds: float
    wall_s: float
    cpu_s: float
    steady_cpu_share: float  # of one core, from STEADY_FROM_S to the recording's end
    exit_code: int
    size_bytes: int
    rss: list[tuple[float, int]]  # (seconds since start, bytes)
    sent: dict[str, int]
    written: dict[str, int]
    device_lost: dict[str, int]
    recorder_lost: dict[str, int]
    host_drops: dict[str, str]

    @property
    def losing(self) -> list[str]:
        return [d for d in DEVICES if self.device_lost[d] or self.recorder_lost[d]]


def run_profile(
    name: str,
    profile: Profile,
    seconds: float,
    folder: Path,
    *,
    quiet: bool = False,
    keep: bool = False,
) -> Result:
    rng = np.random.default_rng(1)
    motion = WalkingRobot(0.22, seconds + 15.0, seed=1)
    clock = draw_clock(rng, device_time_at_origin_s=50.0, drift_ppm=20)
    latency = Latency(min_s=0.0, jitter_s=0.0)
    fog = simulate_fog(motion, clock, latency, rng, model=FogModel(rate_hz=profile.fog_hz))
    imu_model = Gx1Model(period_s=1 / profile.imu_hz)
    imu = simulate_gx1(motion, clock, latency, rng, model=imu_model)
    mocap_model = MocapModel(rate_hz=profile.mocap_hz, loss=0.0)
    mocap, _ = simulate_mocap(motion, clock, latency, rng, model=mocap_model)
    fog_baud = baud_for(profile.fog_hz, FOG_FRAME_BITS)
    imu_baud = baud_for(profile.imu_hz, IMU_FRAME_BITS)
    emulators = {
        "fog": FogEmulator(fog, baud=fog_baud),
        "imu": Gx1Emulator(imu, model=imu_model, baud=imu_baud),
    }
    ports = {key: emulator.start() for key, emulator in emulators.items()}
    server = NatNetServer(mocap, model=mocap_model, command_port=0, data_port=0).start()
    camera = start_fake_camera()
    rig = Rig(
        f"bench {name}",
        {
            "fog": {"backend": "fog_vg941", "port": ports["fog"], "baud": fog_baud},
            "imu": {"backend": "gx1", "port": ports["imu"], "baud": imu_baud},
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
                "exposure_s": min(0.01, 0.5 / profile.camera_fps),
            },
        },
    )
    rig_file, out = folder / f"{name}.yaml", folder / f"{name}.mcap"
    save_rig(rig, rig_file)
    out.unlink(missing_ok=True)
    lbds = str(Path(sys.executable).with_name("lbds"))
    start = time.monotonic()
    process = subprocess.Popen(
        [lbds, "record", "--rig", str(rig_file), "--out", str(out), "--duration", str(seconds)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    rss: list[tuple[float, int]] = []
    steady: list[tuple[float, float]] = []  # (seconds since start, the tree's CPU seconds)
    next_sample = start
    tallies: list[tuple[int, dict[str, int]]] = []  # what the emulators had sent, when
    while True:  # wait4: the recorder's own CPU time (the fake camera is a child too)
        pid, status, usage = os.wait4(process.pid, os.WNOHANG)
        if pid:
            process.returncode = os.waitstatus_to_exitcode(status)
            break
        tallies.append(
            (
                time.time_ns(),
                {
                    "fog": emulators["fog"].sent,
                    "imu": emulators["imu"].sent,
                    "mocap": server.sent,
                    "fog_overflowed": emulators["fog"].overflowed,
                    "imu_overflowed": emulators["imu"].overflowed,
                },
            )
        )
        now = time.monotonic()
        if now - start >= STEADY_FROM_S and now - start <= seconds + 1.0:
            steady.append((now - start, tree_cpu_s(process.pid)))
        if now >= next_sample:
            rss.append((now - start, rss_bytes(process.pid)))
            next_sample += RSS_EVERY_S if seconds > 120 else 1.0
        time.sleep(0.05)
    wall = time.monotonic() - start
    for emulator in emulators.values():
        emulator.stop()
    server.stop()
    camera.kill()
    camera.wait()

    counts: dict[str, int] = {}
    values: dict[str, dict[str, str]] = {}
    last_ns: dict[str, int] = {}  # per topic: its last message's host time
    with AnyReader([out]) as reader:
        for connection, log_ns, raw in reader.messages():
            counts[connection.topic] = counts.get(connection.topic, 0) + 1
            last_ns[connection.topic] = max(last_ns.get(connection.topic, 0), log_ns)
            if connection.topic == "/diagnostics":
                array: Any = reader.deserialize(raw, connection.msgtype)
                for status in array.status:
                    device = status.name.removeprefix("lbds/")
                    values[device] = {kv.key: kv.value for kv in status.values}
    topic = {
        "fog": "/fog",
        "imu": "/imu/raw",
        "mocap": "/mocap/frame",
        "camera": "/camera/image_raw",
    }

    def tally(key: str, device: str) -> int:
        """An emulator's count when the device's last recorded sample arrived (a pty fills, and
        overflows, once the recorder has stopped reading it; a server goes on sending)."""
        until = last_ns.get(topic[device], 0) + 20_000_000
        return next((t[key] for ns, t in reversed(tallies) if ns <= until), 0)

    sent = {d: tally(d, d) for d in ("fog", "imu", "mocap")} | {"camera": -1}
    overflowed = {d: tally(f"{d}_overflowed", d) for d in ("fog", "imu")}
    device_lost: dict[str, int] = {}
    recorder_lost: dict[str, int] = {}
    host_drops: dict[str, str] = {}
    for device in DEVICES:
        v = values.get(device, {})
        gaps = int(v.get("device_lost", 0))
        recorder = int(v.get("recorder_dropped", 0))
        host_drops[device] = v.get("host_drops", "?")
        if device in overflowed:  # a pty: its overflow shows as counter gaps (FOG) or not at all
            moved = min(gaps, overflowed[device])
            gaps -= moved
            recorder += overflowed[device]
        if device == "camera":  # on 127.0.0.1 a frame-id gap or incomplete frame is the host's
            recorder += gaps + int(v.get("incomplete_frames", 0))
            gaps = 0
            host_drops[device] = "frame-id gaps, incomplete frames (127.0.0.1)"
        if device != "camera":  # the emulators lose nothing: what is not written was lost
            missing = max(0, sent[device] - counts.get(topic[device], 0))
            recorder = max(0, missing - gaps)  # frames (the queue counts a frame and its pose)
        device_lost[device] = gaps
        recorder_lost[device] = recorder
    cpu = usage.ru_utime + usage.ru_stime
    (t0, c0), (t1, c1) = (steady[0], steady[-1]) if len(steady) > 1 else ((0.0, 0.0), (1.0, 0.0))
    result = Result(
        name=name,
        profile=profile,
        seconds=seconds,
        wall_s=wall,
        cpu_s=cpu,
        steady_cpu_share=(c1 - c0) / (t1 - t0),
        exit_code=process.returncode,
        size_bytes=out.stat().st_size,
        rss=rss,
        sent=sent,
        written={d: counts.get(topic[d], 0) for d in DEVICES},
        device_lost=device_lost,
        recorder_lost=recorder_lost,
        host_drops=host_drops,
    )
    if not keep:
        out.unlink()
    if not quiet:
        print_result(result)
    return result


def print_result(r: Result) -> None:
    rates = ", ".join(f"{d} {r.profile.rate(d):g}" for d in DEVICES)
    print(f"\nprofile {r.name} ({rates} Hz): {r.seconds:.0f} s recorded ({r.wall_s:.1f} s with "
          "start-up)")  # fmt: skip
    print(f"{'device':<8}{'sent':>10}{'written':>10}{'written Hz':>12}{'device lost':>13}"
          f"{'recorder lost':>15}  host drops counted by")  # fmt: skip
    for d in DEVICES:
        shown = "n/a" if r.sent[d] < 0 else str(r.sent[d])
        print(
            f"{d:<8}{shown:>10}{r.written[d]:>10}{r.written[d] / r.seconds:>12.1f}"
            f"{r.device_lost[d]:>13}{r.recorder_lost[d]:>15}  {r.host_drops[d]}"
        )
    peak = max((b for _, b in r.rss), default=0)
    status = "ok" if r.exit_code == 0 else f"failed ({r.exit_code}: it lost samples)"
    print(
        f"recorder CPU: {100 * r.cpu_s / r.wall_s:.0f} % of one core (start-up included), "
        f"{100 * r.steady_cpu_share:.0f} % recording (from {STEADY_FROM_S:g} s); "
        f"peak RSS {peak / 2**20:.0f} MiB; file {r.size_bytes / 1e6:.0f} MB, "
        f"{r.size_bytes / 1e6 / r.wall_s:.1f} MB/s; "
        f"lost: device {sum(r.device_lost.values())}, recorder {sum(r.recorder_lost.values())}; "
        f"lbds record {status}"
    )
    print("(sent: what the emulators had sent when the device's last recorded sample arrived)")


def find_knee(name: str, result: Result, seconds: float, folder: Path) -> None:
    """Rerun the profile's rates scaled from the stress rates up; print each device's knee."""
    top = result.profile.fog_hz / STRESS.fog_hz
    factors = [f for f in (0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0, 2.5, 3.0, 3.5) if f < top]
    held: dict[str, float] = {}
    lost: dict[str, float] = {d: result.profile.rate(d) for d in result.losing}
    print(f"\nknee of {name}: rates scaled by {', '.join(f'{f:g}' for f in factors)}, "
          f"{seconds:.0f} s each")  # fmt: skip
    for factor in factors:
        profile = STRESS.scaled(factor)
        r = run_profile(f"{name}-knee-{factor:g}", profile, seconds, folder, quiet=True)
        line = ", ".join(
            f"{d} {r.device_lost[d] + r.recorder_lost[d]}"
            + (
                f" ({100 * (r.device_lost[d] + r.recorder_lost[d]) / r.sent[d]:.2f} %)"
                if r.sent[d] > 0
                else ""
            )
            for d in DEVICES
        )
        print(f"  x{factor:<5g} frames lost: {line}")
        for d in DEVICES:
            rate = profile.rate(d)
            if d in r.losing:
                lost[d] = min(lost.get(d, math.inf), rate)
            elif rate < lost.get(d, math.inf):
                held[d] = max(held.get(d, 0.0), rate)
    print(f"{'device':<8}{'held (Hz)':>12}{'lost from (Hz)':>16}")
    for d in DEVICES:
        first_loss = f"{lost[d]:g}" if d in lost else "—"
        print(f"{d:<8}{held.get(d, 0.0):>12g}{first_loss:>16}")


def soak_report(r: Result) -> None:
    """Resident memory after the first minute against the end of the run."""
    after_warmup = next((b for t, b in r.rss if t >= 60.0), 0)
    final = next((b for _, b in reversed(r.rss) if b > 0), 0)
    if not after_warmup or not final:
        print("soak: too short for a first-minute RSS (give --duration of at least 120 s)")
        return
    ratio = final / after_warmup
    verdict = "PASS" if abs(ratio - 1.0) <= SOAK_TOLERANCE else "FAIL"
    print("RSS every 10 s (MiB): " + " ".join(f"{b / 2**20:.0f}" for _, b in r.rss))
    print(
        f"soak: RSS after the first minute {after_warmup / 2**20:.1f} MiB, at the end "
        f"{final / 2**20:.1f} MiB, ratio {ratio:.3f} ({verdict}: within "
        f"{100 * SOAK_TOLERANCE:.0f} %); losses {sum(r.device_lost.values())} device, "
        f"{sum(r.recorder_lost.values())} recorder"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="per profile (not soak)")
    parser.add_argument("--duration", type=float, default=600.0, help="of the soak profile")
    parser.add_argument("--profiles", default="thesis,stress,2x")
    parser.add_argument(
        "--knee-seconds", type=float, default=60.0, help="per knee step; 0: no knee search"
    )
    parser.add_argument("--keep", type=Path, help="keep the recordings in this folder")
    args = parser.parse_args()
    names = args.profiles.split(",")
    unknown = [n for n in names if n not in PROFILES]
    if unknown:
        parser.error(f"unknown profile(s) {', '.join(unknown)}; known: {', '.join(PROFILES)}")
    signal.signal(signal.SIGINT, signal.default_int_handler)
    print(f"host: {os.cpu_count()} cores; load average {os.getloadavg()[0]:.2f} at the start")
    with tempfile.TemporaryDirectory() as scratch:
        folder = args.keep or Path(scratch)
        folder.mkdir(parents=True, exist_ok=True)
        for name in names:
            seconds = args.duration if name == "soak" else args.seconds
            result = run_profile(name, PROFILES[name], seconds, folder, keep=bool(args.keep))
            if name == "soak":
                soak_report(result)
            elif result.losing and args.knee_seconds > 0 and name not in ("thesis",):
                find_knee(name, result, args.knee_seconds, folder)


if __name__ == "__main__":
    main()
