"""Throughput of every stage against its floor, measured in the same run (issue "at the speed of
the data").

    .venv/bin/python bench/throughput.py [--stages writer,recorder,import,export,sync]
        [--record-seconds 60] [--import-mb 600] [--export-seconds 8] [--sync-seconds 40]

One row per stage: its rate, the floor it is measured against (in this run, on this machine) and
the ratio, with the issue's target:

* ``writer``: samples/s of :class:`~lbds.schemas.recording.writer.RecordingWriter` writing FOG,
  GX1 and NatNet samples as the recorder's writer thread does (encoded where they were made, by
  :func:`lbds.schemas.cdr.encode`), against the ``mcap`` writer alone appending the same bytes,
  both with the default chunk compression; and that encoder against rosbags' serializer.
* ``recorder``: ``lbds record`` of the emulated rig (``bench/record_load.py``'s profiles) at the
  thesis's rates (its CPU share of one core; target ≤ 15 %) and at 2× the stress rates (losses per
  stream; target 0).
* ``import``: the whole ``lbds import`` of a ROS 2 MCAP bag (rosbags' writer, ``--import-mb`` of
  1280 × 960 frames) in MB/s against rosbags' own reading of it (target ≥ 0.5).
* ``export``: frames/s of ``lbds export`` of a simulated sensorhex-35 run (target ≥ 30) against
  h5py writing the same arrays alone (its frames, references and kernels, same filters).
* ``sync``: seconds of ``lbds sync`` per recorded second of a simulated sensorhex-22 run (target
  ≤ 0.1).

Simulation, bag writing and the like are not timed. Temporary files go in one folder, deleted
at the end.
"""

import argparse
import json
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import Writer

from lbds.acquire import messages
from lbds.acquire.virtual_rig.scenarios import scenario
from lbds.acquire.virtual_rig.simulate import simulate
from lbds.dataset.camera_sync import synchronise
from lbds.dataset.export import export_split
from lbds.dataset.importers import import_recording
from lbds.schemas import msg_definition, topics
from lbds.schemas.cdr import encode, rosbags_encode
from lbds.schemas.recording.compression import DEFAULT_COMPRESSION, ZstdLevel
from lbds.schemas.recording.writer import RecordingWriter

sys.path.insert(0, str(Path(__file__).resolve().parent))
import import_speed
import record_load
from import_speed import best_of

STAGES = ("writer", "recorder", "import", "export", "sync")


@dataclass(frozen=True)
class Row:
    stage: str
    what: str
    rate: float
    floor: float | None  # None: the target is absolute
    unit: str
    target: str
    ok: bool | None = None

    def line(self) -> str:
        ratio = "" if self.floor is None else f"{self.rate / self.floor:>7.2f}"
        floor = "" if self.floor is None else f"{self.floor:>12.1f}"
        verdict = {None: "", True: "PASS", False: "FAIL"}[self.ok]
        return (
            f"{self.stage:<9}{self.what:<44}{self.rate:>12.2f}{floor:>12}{ratio:>7}  "
            f"{self.unit:<18}{self.target:<22}{verdict}"
        )


def sensor_samples(n: int) -> list[tuple[topics.Topic, dict[str, Any], int]]:
    """FOG, GX1 and NatNet samples in the thesis's proportions (600 : 333 : 120)."""
    out: list[tuple[topics.Topic, dict[str, Any], int]] = []
    bodies = [
        messages.natnet_rigid_body(
            body_id=1,
            name="rhex",
            position=[1.0, 2.0, 0.3],
            orientation_xyzw=[0.0, 0.0, 0.1, 0.99],
            mean_error=2e-4,
            tracking_valid=True,
        )
    ]
    for i in range(n):
        host = 10**18 + i * 950_000
        kind = i % 18
        if kind < 10:
            message = messages.fog_sample(
                host_ns=host,
                counter=i % 65536,
                counter_unwrapped=i,
                angle_counts=[i, -i, 3 * i],
                angle_rad=[i * 1e-6, -i * 1e-6, 3e-6 * i],
            )
            out.append((topics.FOG, message, host))
        elif kind < 16:
            message = messages.gx1_raw_sample(
                host_ns=host,
                timer_ticks=i % 65536,
                timer_ticks_unwrapped=i,
                mag_counts=[1, 2, 3],
                accel_counts=[4, 5, -6],
                gyro_counts=[7, -8, 9],
                magnetic_field_gauss=[0.1, 0.2, 0.3],
                acceleration_g=[0.0, 0.01, -1.0],
                angular_velocity_rad_s=[0.01, -0.02, 0.03],
            )
            out.append((topics.IMU, message, host))
        else:
            message = messages.natnet_frame(
                host_ns=host,
                natnet_version="3.0.0.0",
                frame_number=i,
                timestamp_s=i / 120,
                stamp_camera_mid_exposure=i * 100,
                stamp_data_received=i * 100 + 5,
                stamp_transmit=i * 100 + 9,
                hires_clock_hz=10_000_000,
                rigid_bodies=bodies,
                labeled_markers=[],
            )
            out.append((topics.MOCAP_FRAME, message, host))
    return out


def writer_rows(folder: Path, n: int = 60_000) -> list[Row]:
    samples = sensor_samples(n)
    encoded = [(topic, encode(topic.type_name, message), host) for topic, message, host in samples]

    def lbds_writer() -> None:  # as the recorder's writer thread: the samples come encoded
        with RecordingWriter(folder / "w.mcap") as writer:
            for topic, data, host in encoded:
                writer.write_cdr(topic, data, log_time_ns=host)

    def mcap_alone() -> None:
        with (folder / "m.mcap").open("wb") as f, ZstdLevel(DEFAULT_COMPRESSION):
            writer = Writer(f, compression=DEFAULT_COMPRESSION.mcap_type)
            writer.start(profile="ros2")
            channels = {}
            for topic in (topics.FOG, topics.IMU, topics.MOCAP_FRAME):
                schema = writer.register_schema(
                    topic.type_name, SchemaEncoding.ROS2, msg_definition(topic.type_name).encode()
                )
                channels[topic.name] = writer.register_channel(
                    topic.name, MessageEncoding.CDR, schema
                )
            for topic, data, host in encoded:
                writer.add_message(
                    channels[topic.name], log_time=host, data=data, publish_time=host
                )
            writer.finish()

    def ours() -> None:
        for topic, message, _ in samples:
            encode(topic.type_name, message)

    def reference() -> None:
        for topic, message, _ in samples[: n // 10]:
            rosbags_encode(topic.type_name, message)

    lbds_s, mcap_s = best_of(3, lbds_writer), best_of(3, mcap_alone)
    ours_s, rosbags_s = best_of(3, ours), best_of(3, reference) * 10
    return [
        Row(
            "writer",
            "RecordingWriter.write_cdr (the recorder's)",
            n / lbds_s,
            n / mcap_s,
            "samples/s",
            "vs mcap, pre-encoded",
        ),
        Row(
            "writer",
            "lbds encode (compiled per type)",
            n / ours_s,
            n / rosbags_s,
            "samples/s",
            "vs rosbags' serializer",
        ),
    ]


def recorder_rows(folder: Path, seconds: float) -> list[Row]:
    rows = []
    for name, target in (("thesis", "CPU ≤ 15 % of a core"), ("2x", "0 losses")):
        result = record_load.run_profile(name, record_load.PROFILES[name], seconds, folder)
        record_load.print_result(result)
        cpu = 100 * result.steady_cpu_share  # once started (start-up is seconds, once)
        lost = sum(result.device_lost.values()) + sum(result.recorder_lost.values())
        if name == "thesis":
            rows.append(
                Row(
                    "recorder",
                    "lbds record, thesis rates: CPU",
                    cpu,
                    None,
                    "% of one core",
                    target,
                    cpu <= 15.0,
                )
            )
        rows.append(
            Row(
                "recorder",
                f"lbds record, {name}: frames lost",
                lost,
                None,
                "frames",
                "0 losses",
                lost == 0,
            )
        )
    return rows


def import_rows(folder: Path, size_mb: float) -> list[Row]:
    run = simulate(scenario("sensorhex-22", duration_s=6.0), out=folder / "imp.mcap", seed=4)
    samples, calibration = import_speed.run_samples(run.recording)
    bag = import_speed.write_bag(
        "ros2_mcap", folder / "bag", samples, calibration, int(size_mb * 1e6)
    )
    mb = import_speed.bag_bytes(bag) / 1e6
    import_speed.read_with_rosbags(bag)  # the page cache warm for both
    rosbags_s = best_of(2, lambda: import_speed.read_with_rosbags(bag))
    out = folder / "imported.mcap"
    import_s = best_of(2, lambda: import_recording(bag, out=out, exposure_s=0.03))
    rate, floor = mb / import_s, mb / rosbags_s
    return [
        Row(
            "import",
            f"lbds import of a {mb:.0f} MB ROS 2 bag",
            rate,
            floor,
            "MB/s",
            "≥ 0.5 × rosbags",
            rate >= 0.5 * floor,
        )
    ]


def h5py_alone(split: Path, out: Path) -> tuple[int, float]:
    """Frames and seconds: the split's big arrays written again by h5py alone, same filters."""
    with h5py.File(split, "r") as f:
        (sequence,) = f["sequences"].values()
        arrays = {
            key: sequence[path][()]
            for key, path in (
                ("blurred", "frames/blurred"),
                ("sharp", "frames/sharp"),
                ("kernels", "psf/kernels"),
            )
            if path in sequence
        }
        options = {
            key: (
                sequence[path].compression,
                sequence[path].compression_opts,
                sequence[path].shuffle,
            )
            for key, path in (
                ("blurred", "frames/blurred"),
                ("sharp", "frames/sharp"),
                ("kernels", "psf/kernels"),
            )
            if path in sequence
        }
    began = time.perf_counter()
    with h5py.File(out, "w") as f:
        for key, array in arrays.items():
            compression, level, shuffle = options[key]
            f.create_dataset(
                key,
                data=array,
                chunks=(1, *array.shape[1:]),
                compression=compression,
                compression_opts=level,
                shuffle=shuffle,
            )
    return len(arrays["blurred"]), time.perf_counter() - began


def export_rows(folder: Path, seconds: float) -> list[Row]:
    run = simulate(scenario("sensorhex-35", duration_s=seconds), out=folder / "e.mcap", seed=1)
    sync = synchronise(run.recording)
    sync_path = folder / "e.sync.json"
    sync_path.write_text(json.dumps(sync.to_json()))
    split = folder / "e.h5"
    began = time.perf_counter()
    summary = export_split([run.recording], split="Bench", out=split, sync_paths=[sync_path])
    export_s = time.perf_counter() - began
    frames = sum(summary.sequences.values())
    n, floor_s = h5py_alone(split, folder / "alone.h5")
    return [
        Row(
            "export",
            f"lbds export, sensorhex-35 ({frames} frames)",
            frames / export_s,
            n / floor_s,
            "frames/s",
            "≥ 30 frames/s",
            frames / export_s >= 30.0,
        )
    ]


def sync_rows(folder: Path, seconds: float) -> list[Row]:
    run = simulate(scenario("sensorhex-22", duration_s=seconds), out=folder / "s.mcap", seed=2)
    began = time.perf_counter()
    synchronise(run.recording)
    per_second = (time.perf_counter() - began) / seconds
    return [
        Row(
            "sync",
            f"lbds sync, sensorhex-22 ({seconds:g} s)",
            per_second,
            None,
            "s per recorded s",
            "≤ 0.1",
            per_second <= 0.1,
        )
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stages", default=",".join(STAGES))
    parser.add_argument("--record-seconds", type=float, default=60.0)
    parser.add_argument("--import-mb", type=float, default=600.0)
    parser.add_argument("--export-seconds", type=float, default=8.0)
    parser.add_argument("--sync-seconds", type=float, default=40.0)
    args = parser.parse_args()
    stages = [s for s in args.stages.split(",") if s]
    unknown = [s for s in stages if s not in STAGES]
    if unknown:
        parser.error(f"unknown stage(s) {', '.join(unknown)}; known: {', '.join(STAGES)}")
    rows: list[Row] = []
    with tempfile.TemporaryDirectory(prefix="lbds-throughput-") as tmp:
        folder = Path(tmp)
        for stage in stages:
            print(f"{stage} …", flush=True)
            if stage == "writer":
                rows += writer_rows(folder)
            elif stage == "recorder":
                rows += recorder_rows(folder, args.record_seconds)
            elif stage == "import":
                rows += import_rows(folder, args.import_mb)
            elif stage == "export":
                rows += export_rows(folder, args.export_seconds)
            else:
                rows += sync_rows(folder, args.sync_seconds)
    print(
        f"\n{'stage':<9}{'what':<44}{'rate':>12}{'floor':>12}{'ratio':>7}  {'unit':<18}"
        f"{'target':<22}"
    )
    for row in rows:
        print(row.line())
    load = " ".join(Path("/proc/loadavg").read_text().split()[:3])
    print(f"(load average at the end: {load})")


if __name__ == "__main__":
    main()
