"""Speed of ``lbds import`` against rosbags' own reading of the same bag (target: ≥ 0.5).

    .venv/bin/python bench/import_speed.py [--scenario sensorhex-22] [--duration 6] [--seed 4]
        [--size-mb 600] [--formats ros1,ros2_mcap] [--repeats 2] [--profile]

Simulates one run of the virtual rig (not timed) and writes it, repeated end to end until the
bag holds ``--size-mb`` MB, as a ROS 1 bag and as a ROS 2 MCAP bag with rosbags' own writers
(``sensor_msgs/msg/Image`` mono8 at the run's 1280 × 960, ``Imu``, ``CameraInfo`` per frame,
``PoseStamped``; not timed). Then, in the same run, for each bag:

* **rosbags**: :class:`rosbags.highlevel.AnyReader` reads and deserialises every message;
* **import, reading**: the importer's reading of the bag alone: its source
  (:func:`lbds.dataset.importers.open_source`) opened and every sample of the chosen topics
  read, deserialised and converted (images into the encoding lbds writes, IMU samples, poses,
  the CameraInfo into the calibration), nothing written;
* **import, whole**: :func:`lbds.dataset.importers.import_recording` of the same bag (the library
  function, in this process: that reading, the source's sha256 on a second thread, and the
  recording written with zstd-compressed chunks on a third, its metadata last).

Each is timed ``--repeats`` times in turn and its best time kept (the bag is in the page cache
for all). MB/s is the bag's size on disk over that time; a ratio is the import's MB/s over
rosbags'. Issue 13's acceptance, "import reads a bag at no less than half of rosbags' own reading
speed", is judged on the reading (PASS: ≥ 0.5 on every bag); the whole import's ratio is printed
beside it with its own verdict, since writing (zstd) is most of its time. ``--profile`` prints
the whole import's 25 most expensive functions (cProfile, by own time: the writer thread's work
is not in it) after the table.
"""

import argparse
import cProfile
import logging
import pstats
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Ros2Writer
from rosbags.typesys import Stores, get_typestore

from lbds.acquire.virtual_rig.scenarios import scenario
from lbds.acquire.virtual_rig.simulate import simulate
from lbds.dataset.importers import TopicChoice, import_recording, open_source
from lbds.schemas.recording.reader import Recording
from lbds.schemas.topics import CAMERA_IMAGE, IMU, META_CALIBRATION, MOCAP_FRAME

TARGET_RATIO = 0.5
FORMATS = ("ros1", "ros2_mcap")
G = 9.80665


@dataclass(frozen=True)
class Sample:
    """One message of the run, as plain values: ``kind`` image, imu or pose."""

    kind: str
    log_ns: int
    stamp_ns: int
    values: tuple[Any, ...]


def run_samples(recording: Path) -> tuple[list[Sample], dict[str, Any]]:
    """The run's frames, IMU samples and mocap poses in log order, and its calibration."""
    samples = []
    with Recording(recording) as rec:
        calibration = rec.metadata()[META_CALIBRATION]
        for item in rec.messages([CAMERA_IMAGE.name, IMU.name, MOCAP_FRAME.name]):
            m = item.message
            if item.topic == CAMERA_IMAGE.name:
                values: tuple[Any, ...] = (m.width, m.height, np.frombuffer(m.data, np.uint8))
                kind = "image"
            elif item.topic == IMU.name:
                values = (list(m.angular_velocity_rad_s), [G * a for a in m.acceleration_g])
                kind = "imu"
            elif m.rigid_bodies:
                body = m.rigid_bodies[0]
                p, q = body.position, body.orientation
                values = ((p.x, p.y, p.z), (q.x, q.y, q.z, q.w))
                kind = "pose"
            else:
                continue
            # the GX1's own time has 6.5536 ms ticks, repeated between its 3 ms samples: an IMU
            # driver's header stamp is its receive time (lbds import drops repeated stamps)
            stamp = item.log_time_ns if kind == "imu" else item.publish_time_ns
            samples.append(Sample(kind, item.log_time_ns, stamp, values))
    return samples, calibration


class BagMessages:
    """rosbags messages of one type store (ROS 1 or ROS 2 field names) from :class:`Sample`."""

    def __init__(self, kind: str, calibration: dict[str, Any]) -> None:
        self.ros1 = kind == "ros1"
        self.store = get_typestore(Stores.ROS1_NOETIC if self.ros1 else Stores.ROS2_HUMBLE)
        self.types = self.store.types
        self.seq = 0
        self.k = np.asarray(calibration["camera_matrix"], np.float64).ravel()

    def header(self, ns: int, frame: str) -> Any:
        self.seq += 1
        stamp = self.types["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
        extra = {"seq": self.seq} if self.ros1 else {}
        return self.types["std_msgs/msg/Header"](**extra, stamp=stamp, frame_id=frame)

    def vector(self, v: Any) -> Any:
        return self.types["geometry_msgs/msg/Vector3"](x=v[0], y=v[1], z=v[2])

    def quaternion(self, q: Any) -> Any:
        return self.types["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])

    def image(self, ns: int, width: int, height: int, data: np.ndarray) -> Any:
        return self.types["sensor_msgs/msg/Image"](
            header=self.header(ns, "cam0"), height=height, width=width, encoding="mono8",
            is_bigendian=0, step=width, data=data,
        )  # fmt: skip

    def camera_info(self, ns: int, width: int, height: int) -> Any:
        p = np.hstack([self.k.reshape(3, 3), np.zeros((3, 1))]).ravel()
        arrays = {"d": np.zeros(5), "k": self.k, "r": np.eye(3).ravel(), "p": p}
        if self.ros1:
            arrays = {name.upper(): value for name, value in arrays.items()}
        roi = self.types["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        )
        return self.types["sensor_msgs/msg/CameraInfo"](
            header=self.header(ns, "cam0"), height=height, width=width,
            distortion_model="plumb_bob", binning_x=0, binning_y=0, roi=roi, **arrays,
        )  # fmt: skip

    def imu(self, ns: int, w: Any, a: Any) -> Any:
        return self.types["sensor_msgs/msg/Imu"](
            header=self.header(ns, "imu"), orientation=self.quaternion((0, 0, 0, 1)),
            orientation_covariance=np.zeros(9), angular_velocity=self.vector(w),
            angular_velocity_covariance=np.zeros(9), linear_acceleration=self.vector(a),
            linear_acceleration_covariance=np.zeros(9),
        )  # fmt: skip

    def pose(self, ns: int, p: Any, q: Any) -> Any:
        point = self.types["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2])
        pose = self.types["geometry_msgs/msg/Pose"](position=point, orientation=self.quaternion(q))
        return self.types["geometry_msgs/msg/PoseStamped"](header=self.header(ns, "world"),
                                                           pose=pose)  # fmt: skip

    def serialize(self, message: Any, type_name: str) -> bytes:
        if self.ros1:
            return bytes(self.store.serialize_ros1(message, type_name))
        return bytes(self.store.serialize_cdr(message, type_name))


def repeated(samples: list[Sample], size_bytes: int) -> Iterator[tuple[int, Sample]]:
    """``(shift_ns, sample)``: the run end to end, each pass shifted by the run's span, until
    about ``size_bytes`` of image data have gone by."""
    image_bytes = sum(s.values[2].nbytes for s in samples if s.kind == "image")
    span = samples[-1].log_ns - samples[0].log_ns + 100_000_000
    passes = max(1, -(-size_bytes // max(image_bytes, 1)))
    for k in range(passes):
        for sample in samples:
            yield k * span, sample


def write_bag(kind: str, path: Path, samples: list[Sample], calibration: dict[str, Any],
              size_bytes: int) -> Path:  # fmt: skip
    """The run as a ROS 1 bag (``kind`` ros1) or a ROS 2 MCAP bag (``ros2_mcap``)."""
    build = BagMessages(kind, calibration)
    writer: Any = (
        Ros1Writer(path)
        if kind == "ros1"
        else Ros2Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    )
    topics = {
        "image": ("/cam0/image_raw", "sensor_msgs/msg/Image"),
        "info": ("/cam0/camera_info", "sensor_msgs/msg/CameraInfo"),
        "imu": ("/imu0", "sensor_msgs/msg/Imu"),
        "pose": ("/vicon/SensoRHex/pose", "geometry_msgs/msg/PoseStamped"),
    }
    with writer:
        connections = {
            role: writer.add_connection(topic, type_name, typestore=build.store)
            for role, (topic, type_name) in topics.items()
        }

        def put(role: str, log_ns: int, message: Any) -> None:
            writer.write(connections[role], log_ns, build.serialize(message, topics[role][1]))

        for shift, s in repeated(samples, size_bytes):
            log_ns, stamp = s.log_ns + shift, s.stamp_ns + shift
            if s.kind == "image":
                width, height, data = s.values
                put("image", log_ns, build.image(stamp, width, height, data))
                put("info", log_ns, build.camera_info(stamp, width, height))
            elif s.kind == "imu":
                put("imu", log_ns, build.imu(stamp, *s.values))
            else:
                put("pose", log_ns, build.pose(stamp, *s.values))
    return path


def bag_bytes(path: Path) -> int:
    files = [path] if path.is_file() else [p for p in path.rglob("*") if p.is_file()]
    return sum(p.stat().st_size for p in files)


def read_with_rosbags(path: Path) -> int:
    """Read and deserialise every message of the bag; returns the message count."""
    count = 0
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        for connection, _log_ns, raw in reader.messages():
            reader.deserialize(raw, connection.msgtype)
            count += 1
    return count


def read_with_the_importer(path: Path) -> int:
    """The importer's reading alone: every sample of its chosen topics; returns their count."""
    count = 0
    with open_source(path, TopicChoice()) as source:
        for _event in source.events():
            count += 1
    return count


def best_of(repeats: int, work: Callable[[], Any]) -> float:
    times = []
    for _ in range(repeats):
        began = time.perf_counter()
        work()
        times.append(time.perf_counter() - began)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="sensorhex-22")
    parser.add_argument("--duration", type=float, default=6.0, help="seconds of walk simulated")
    parser.add_argument("--seed", type=int, default=4)
    parser.add_argument("--size-mb", type=float, default=600.0, help="image data per bag, MB")
    parser.add_argument("--formats", default=",".join(FORMATS))
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--profile", action="store_true")
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR)  # the imports' notes (no R_camera_imu) are expected
    formats = [f for f in args.formats.split(",") if f]
    rows = []
    with tempfile.TemporaryDirectory(prefix="lbds-import-bench-") as tmp:
        folder = Path(tmp)
        print(f"simulating {args.scenario}, {args.duration:g} s (not timed) …", flush=True)
        run = simulate(
            scenario(args.scenario, duration_s=args.duration), out=folder / "run.mcap",
            seed=args.seed,
        )  # fmt: skip
        samples, calibration = run_samples(run.recording)
        for kind in formats:
            print(f"writing the {kind} bag (not timed) …", flush=True)
            bag = write_bag(
                kind, folder / f"run_{kind}{'.bag' if kind == 'ros1' else ''}", samples,
                calibration, int(args.size_mb * 1e6),
            )  # fmt: skip
            size = bag_bytes(bag)
            out = folder / f"imported_{kind}.mcap"
            messages = read_with_rosbags(bag)  # warms the page cache for both
            rosbags_s = best_of(args.repeats, lambda bag=bag: read_with_rosbags(bag))
            reading_s = best_of(args.repeats, lambda bag=bag: read_with_the_importer(bag))
            import_s = best_of(
                args.repeats, lambda bag=bag, out=out: import_recording(bag, out=out,
                                                                        exposure_s=0.03),
            )  # fmt: skip
            rows.append((kind, size, messages, rosbags_s, reading_s, import_s, bag_bytes(out)))
            if args.profile:
                profiler = cProfile.Profile()
                profiler.runcall(import_recording, bag, out=out, exposure_s=0.03)
                pstats.Stats(profiler).sort_stats("tottime").print_stats(25)
            for path in (bag, out):
                if path.is_file():
                    path.unlink()
    print(f"{'':<21}{'rosbags':>14}{'import, reading':>22}{'import, whole':>22}")
    print(f"{'bag':<11}{'MB':>6}{'msgs':>6}{'s':>7}{'MB/s':>7}{'s':>7}{'MB/s':>7}{'ratio':>8}"
          f"{'s':>7}{'MB/s':>7}{'ratio':>8}{'out MB':>8}")  # fmt: skip
    reading_ok, whole_ok = [], []
    for kind, size, messages, rosbags_s, reading_s, import_s, out_size in rows:
        mb = size / 1e6
        reading_ok.append(rosbags_s / reading_s >= TARGET_RATIO)
        whole_ok.append(rosbags_s / import_s >= TARGET_RATIO)
        print(f"{kind:<11}{mb:>6.0f}{messages:>6}{rosbags_s:>7.2f}{mb / rosbags_s:>7.0f}"
              f"{reading_s:>7.2f}{mb / reading_s:>7.0f}{rosbags_s / reading_s:>8.2f}"
              f"{import_s:>7.2f}{mb / import_s:>7.0f}{rosbags_s / import_s:>8.2f}"
              f"{out_size / 1e6:>8.0f}")  # fmt: skip
    for name, ok in (("reading", reading_ok), ("whole", whole_ok)):
        verdict = "PASS" if all(ok) else "FAIL"
        print(
            f"import, {name}: ≥ {TARGET_RATIO:g} × rosbags' reading speed on every bag: {verdict}"
        )


if __name__ == "__main__":
    main()
