"""One short virtual-rig run written as others would have recorded it (for ``lbds import``).

``import_sources`` simulates 3.5 s of sensorhex-22 (seed 4) once per session and writes, in one
pass over it, a ROS 1 bag, a ROS 2 sqlite3 bag, a ROS 2 MCAP bag (rosbags' writers: Image, Imu,
CameraInfo, PoseStamped) and an ASL folder (cam0, imu0, vicon0, with sensor.yaml files).

What a ROS driver would stamp: the camera's header stamp is its device time (the recording's
``publish_time``), the bag's record time the host receive time; the IMU and the mocap are stamped
with the true host time of each sample (drivers on a synchronised clock: the GX1's regular
sampling instants, reconstructed from its tick counts, mapped by the truth's clock; the mocap's
mid-exposure stamps mapped likewise). The ASL folder has one clock: every sample's timestamp is
its true host time (the camera's: its stamp event).
"""

import json
import subprocess
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import yaml

from lbds.acquire.virtual_rig.scenarios import scenario
from lbds.acquire.virtual_rig.simulate import simulate
from lbds.schemas.devices import GX1_TICK_S
from lbds.schemas.recording.reader import Recording
from lbds.schemas.topics import CAMERA_IMAGE, IMU, META_RIG, META_RUN, MOCAP_FRAME

#: Topics of the bags.
IMAGE_TOPIC, IMU_TOPIC, INFO_TOPIC, POSE_TOPIC = (
    "/cam0/image_raw", "/imu0", "/cam0/camera_info", "/vicon/SensoRHex/pose",
)  # fmt: skip


@dataclass(frozen=True)
class ImportSources:
    """The simulated run and the four sources written from it."""

    recording: Path
    truth: dict[str, Any]
    calibration: Path  # R_camera_imu, R_camera_body and the target (no camera fields)
    asl_calibration: Path  # R_camera_body and the target (R_camera_imu from the sensor.yaml)
    ros1: Path
    ros2_sqlite3: Path
    ros2_mcap: Path
    asl: Path


def _host_ns(truth: dict[str, Any], clock: str, device_s: np.ndarray) -> np.ndarray:
    c = truth["clocks"][clock]
    host_s = c["rate"] * device_s + c["offset_s"]
    return int(truth["time_origin_ns"]) + np.round(host_s * 1e9).astype(np.int64)


def _gx1_sample_times(ticks: np.ndarray, period_s: float) -> np.ndarray:
    """The GX1's continuous sampling instants (s) from its tick counts: a regular grid
    ``c0 + i · period`` whose every instant the ticks floor (samples are never dropped here)."""
    i = np.arange(ticks.size)
    lo = np.max(ticks * GX1_TICK_S - i * period_s)
    hi = np.min((ticks + 1) * GX1_TICK_S - i * period_s)
    assert hi > lo, "the GX1 samples are not on one regular grid"
    return 0.5 * (lo + hi) + i * period_s


class _Bags:
    """The three rosbags writers fed with the same messages."""

    def __init__(self, folder: Path) -> None:
        from rosbags.rosbag1 import Writer as Writer1
        from rosbags.rosbag2 import StoragePlugin
        from rosbags.rosbag2 import Writer as Writer2
        from rosbags.typesys import Stores, get_typestore

        self.paths = {
            "ros1": folder / "run.bag",
            "ros2_sqlite3": folder / "run_sqlite3",
            "ros2_mcap": folder / "run_mcap",
        }
        self.stores = {"ros1": get_typestore(Stores.ROS1_NOETIC)}
        self.stores["ros2_sqlite3"] = self.stores["ros2_mcap"] = get_typestore(Stores.ROS2_HUMBLE)
        self.writers: dict[str, Any] = {
            "ros1": Writer1(self.paths["ros1"]),
            "ros2_sqlite3": Writer2(
                self.paths["ros2_sqlite3"], version=9, storage_plugin=StoragePlugin.SQLITE3
            ),
            "ros2_mcap": Writer2(
                self.paths["ros2_mcap"], version=9, storage_plugin=StoragePlugin.MCAP
            ),
        }
        self.connections: dict[tuple[str, str], Any] = {}
        self.seq = 0
        for writer in self.writers.values():
            writer.open()

    def write(self, topic: str, type_name: str, log_ns: int, fields: dict[str, Any]) -> None:
        self.seq += 1
        for name, writer in self.writers.items():
            store = self.stores[name]
            if (name, topic) not in self.connections:
                self.connections[name, topic] = writer.add_connection(
                    topic, type_name, typestore=store
                )
            message = _build(store, type_name, fields, ros1=name == "ros1", seq=self.seq)
            data = (
                store.serialize_ros1(message, type_name)
                if name == "ros1"
                else store.serialize_cdr(message, type_name)
            )
            writer.write(self.connections[name, topic], log_ns, data)

    def close(self) -> None:
        for writer in self.writers.values():
            writer.close()


def _build(store: Any, type_name: str, fields: dict[str, Any], *, ros1: bool, seq: int) -> Any:
    """A rosbags message of ``type_name`` from plain values (nested dicts for sub-messages)."""
    types = store.types
    _, defs = store.fielddefs[type_name]
    kwargs: dict[str, Any] = {}
    for name, (node, detail) in defs:
        if name == "seq" and ros1:
            kwargs[name] = seq
            continue
        key = name.lower() if ros1 else name
        value = fields.get(key, fields.get(name))
        if node == 2:  # a sub-message
            kwargs[name] = _build(store, detail, value or {}, ros1=ros1, seq=seq)
        elif node == 1:
            kwargs[name] = value if value is not None else (
                "" if detail[0] == "string" else 0)  # fmt: skip
        else:
            (_inner, inner), length = detail
            dtype = {"float64": np.float64, "uint8": np.uint8}.get(inner[0], np.float64)
            if value is None:
                value = np.zeros(length or 0, dtype)
            kwargs[name] = np.asarray(value, dtype=dtype) if not isinstance(value, bytes) else (
                np.frombuffer(value, dtype=np.uint8))  # fmt: skip
    return types[type_name](**kwargs)


def _stamp(ns: int) -> dict[str, int]:
    return {"sec": int(ns) // 10**9, "nanosec": int(ns) % 10**9}


def _run_samples(run: Path, truth: dict[str, Any]) -> Iterator[tuple[int, str, dict[str, Any]]]:
    """(log_ns, kind, values) of the run's frames, IMU samples and mocap poses in log order."""
    with Recording(run) as rec:
        devices = rec.metadata()[META_RIG]["devices"]
        imu = {"ticks": [], "log": []}
        for item in rec.messages([IMU.name]):
            imu["ticks"].append(item.message.timer_ticks_unwrapped)
            imu["log"].append(item.log_time_ns)
        continuous = _gx1_sample_times(np.asarray(imu["ticks"]), devices["imu"]["period_s"])
        imu_ns = iter(_host_ns(truth, "imu", continuous).tolist())
        for item in rec.messages([CAMERA_IMAGE.name, IMU.name, MOCAP_FRAME.name]):
            msg = item.message
            if item.topic == CAMERA_IMAGE.name:
                yield item.log_time_ns, "image", {
                    "stamp_ns": item.publish_time_ns,
                    "width": msg.width, "height": msg.height, "data": bytes(msg.data),
                }  # fmt: skip
            elif item.topic == IMU.name:
                w = list(msg.angular_velocity_rad_s)
                a = [9.80665 * g for g in msg.acceleration_g]
                yield item.log_time_ns, "imu", {"stamp_ns": next(imu_ns), "w": w, "a": a}
            else:
                body = msg.rigid_bodies[0]
                device_s = np.array([msg.stamp_camera_mid_exposure / msg.hires_clock_hz])
                p, q = body.position, body.orientation
                yield item.log_time_ns, "pose", {
                    "stamp_ns": int(_host_ns(truth, "mocap", device_s)[0]),
                    "p": [p.x, p.y, p.z], "q": [q.x, q.y, q.z, q.w],
                }  # fmt: skip


def write_sources(run: Path, truth: dict[str, Any], folder: Path) -> ImportSources:
    """The bags and the ASL folder of a simulated run (module docstring)."""
    recorded = truth["recorded_calibration"]
    calibration = folder / "rig-calibration.yaml"
    keys = ("R_camera_imu", "R_camera_body", "target")
    calibration.write_text(yaml.safe_dump({key: recorded[key] for key in keys}))
    asl_calibration = folder / "asl-calibration.yaml"
    asl_calibration.write_text(yaml.safe_dump({key: recorded[key] for key in keys[1:]}))
    bags = _Bags(folder)
    asl = folder / "asl" / "mav0"
    for name in ("cam0/data", "imu0", "vicon0"):
        (asl / name).mkdir(parents=True)
    csvs = {
        "cam0": (asl / "cam0/data.csv").open("w"),
        "imu0": (asl / "imu0/data.csv").open("w"),
        "vicon0": (asl / "vicon0/data.csv").open("w"),
    }
    csvs["cam0"].write("#timestamp [ns],filename\n")
    w_a = [f"w_RS_S_{i} [rad s^-1]" for i in "xyz"] + [f"a_RS_S_{i} [m s^-2]" for i in "xyz"]
    csvs["imu0"].write(f"#timestamp [ns],{','.join(w_a)}\n")
    csvs["vicon0"].write("#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],q_RS_w [],"
                         "q_RS_x [],q_RS_y [],q_RS_z []\n")  # fmt: skip
    k = np.asarray(recorded["camera_matrix"])
    width, height = recorded["image_size"]
    info = {
        "height": height, "width": width, "distortion_model": "plumb_bob", "d": [0.0] * 5,
        "k": k.ravel().tolist(), "r": np.eye(3).ravel().tolist(),
        "p": np.hstack([k, np.zeros((3, 1))]).ravel().tolist(),
    }  # fmt: skip
    camera = truth["clocks"]["camera"]
    for log_ns, kind, v in _run_samples(run, truth):
        if kind == "image":
            head = {"stamp": _stamp(v["stamp_ns"]), "frame_id": "cam0"}
            image = {"header": head, "height": v["height"], "width": v["width"],
                     "encoding": "mono8", "is_bigendian": 0, "step": v["width"],
                     "data": v["data"]}  # fmt: skip
            bags.write(IMAGE_TOPIC, "sensor_msgs/msg/Image", log_ns, image)
            bags.write(INFO_TOPIC, "sensor_msgs/msg/CameraInfo", log_ns, {"header": head} | info)
            host_s = camera["rate"] * v["stamp_ns"] / 1e9 + camera["offset_s"]
            stamp = int(truth["time_origin_ns"]) + round(host_s * 1e9)
            pixels = np.frombuffer(v["data"], np.uint8).reshape(v["height"], v["width"])
            cv2.imwrite(str(asl / "cam0/data" / f"{stamp}.png"), pixels)
            csvs["cam0"].write(f"{stamp},{stamp}.png\n")
        elif kind == "imu":
            w, a = v["w"], v["a"]
            head = {"stamp": _stamp(v["stamp_ns"]), "frame_id": "imu"}
            imu = {"header": head, "orientation": {"w": 1.0},
                   "angular_velocity": dict(zip("xyz", w, strict=True)),
                   "linear_acceleration": dict(zip("xyz", a, strict=True))}  # fmt: skip
            bags.write(IMU_TOPIC, "sensor_msgs/msg/Imu", log_ns, imu)
            csvs["imu0"].write(f"{v['stamp_ns']},{','.join(map(repr, [*w, *a]))}\n")
        else:
            p, q = v["p"], v["q"]
            pose = {"header": {"stamp": _stamp(v["stamp_ns"]), "frame_id": "world"},
                    "pose": {"position": dict(zip("xyz", p, strict=True)),
                             "orientation": dict(zip("xyzw", q, strict=True))}}  # fmt: skip
            bags.write(POSE_TOPIC, "geometry_msgs/msg/PoseStamped", log_ns, pose)
            csvs["vicon0"].write(f"{v['stamp_ns']},{','.join(map(repr, [*p, q[3], *q[:3]]))}\n")
    bags.close()
    for f in csvs.values():
        f.close()
    r_camera_imu = np.asarray(recorded["R_camera_imu"])
    fx, fy, cx, cy = (float(k[i, j]) for i, j in ((0, 0), (1, 1), (0, 2), (1, 2)))
    t_bs_camera = np.eye(4)
    t_bs_camera[:3, :3] = r_camera_imu.T  # camera → body (= IMU) axes
    sensor = {
        "sensor_type": "camera", "rate_hz": 15, "resolution": [width, height],
        "camera_model": "pinhole", "intrinsics": [fx, fy, cx, cy],
        "distortion_model": "radial-tangential", "distortion_coefficients": [0.0] * 4,
        "T_BS": {"cols": 4, "rows": 4, "data": t_bs_camera.ravel().tolist()},
    }  # fmt: skip
    (asl / "cam0/sensor.yaml").write_text("%YAML:1.0\n" + yaml.safe_dump(sensor))
    imu_sensor = {"sensor_type": "imu", "rate_hz": 333,
                  "T_BS": {"cols": 4, "rows": 4, "data": np.eye(4).ravel().tolist()}}  # fmt: skip
    (asl / "imu0/sensor.yaml").write_text("%YAML:1.0\n" + yaml.safe_dump(imu_sensor))
    return ImportSources(
        run, truth, calibration, asl_calibration, bags.paths["ros1"], bags.paths["ros2_sqlite3"],
        bags.paths["ros2_mcap"], asl.parent,
    )  # fmt: skip


@pytest.fixture(scope="session")
def import_sources(tmp_path_factory: pytest.TempPathFactory) -> ImportSources:
    """3.5 s of sensorhex-22 (seed 4) as two ROS 2 bags, a ROS 1 bag and an ASL folder."""
    folder = tmp_path_factory.mktemp("import")
    result = simulate(scenario("sensorhex-22", duration_s=3.5), out=folder / "run.mcap", seed=4)
    truth = json.loads(result.truth.read_text())
    with Recording(result.recording) as rec:
        assert rec.metadata()[META_RUN]["source"] == "simulated"
    return write_sources(result.recording, truth, folder)


@pytest.fixture
def import_refused(capfd: pytest.CaptureFixture[str]) -> Callable[..., str]:
    """``lbds import ARGS``; asserts exit status 1 and returns its stderr, captured at the file
    descriptor (what FFmpeg or OpenCV print is in it too).

    Run through the CLI's own entry point (:func:`lbds.tools.cli.main`) in this process, without
    a new interpreter's start-up, except for a video: the importer turns FFmpeg's log level down
    before OpenCV first loads, which in this process it did long before.
    """
    from lbds.dataset.importers.video import VIDEO_SUFFIXES
    from lbds.tools.cli import main

    def run(*args: str | Path) -> str:
        if any(Path(str(arg)).suffix.lower() in VIDEO_SUFFIXES for arg in args):
            done = subprocess.run(
                [str(Path(sys.executable).with_name("lbds")), "import", *map(str, args)],
                capture_output=True, text=True, timeout=120, check=False,
            )  # fmt: skip
            assert done.returncode == 1, done.stdout
            return done.stderr.strip()
        capfd.readouterr()
        argv, sys.argv = sys.argv, ["lbds", "import", *map(str, args)]
        code: int | str | None = 0
        try:
            main()
        except SystemExit as done:
            code = done.code
        finally:
            sys.argv = argv
        out, err = capfd.readouterr()
        assert code == 1, (code, out, err)
        return err.strip()

    return run
