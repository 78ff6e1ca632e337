"""``lbds import``'s codecs, its choice of topics and its one-line refusals of bad inputs."""

from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from lbds.dataset.importers import TopicChoice, import_recording
from lbds.dataset.importers.asl import camera_calibration, read_sensor_yaml
from lbds.dataset.importers.codecs import (
    camera_info_calibration,
    convert_image,
    decode_compressed,
    pose_sample,
)
from lbds.schemas.errors import ConfigError, InputError

EUROC = Path(__file__).resolve().parents[1] / "data" / "fixtures" / "euroc-imu-april"
ENCODINGS = (
    "mono8, 8uc1, rgb8, bgr8, rgba8, bgra8, mono16, 16uc1, bayer_rggb8, bayer_bggr8, "
    "bayer_gbrg8, bayer_grbg8"
)


# --- codecs ------------------------------------------------------------------------------------


def test_16_bit_grey_keeps_its_high_byte_in_either_byte_order_and_row_padding_goes() -> None:
    words = np.array([[0x1234, 0xFF00, 0x0080]], dtype="<u2")
    padded = words.tobytes() + b"\x00\x00"  # step 8 for 6 bytes of pixels
    little = convert_image(encoding="mono16", width=3, height=1, step=8, data=padded)
    assert (little.encoding, little.data) == ("mono8", bytes([0x12, 0xFF, 0x00]))
    big = convert_image(
        encoding="16UC1", width=3, height=1, step=6, data=words.astype(">u2").tobytes(),
        big_endian=True,
    )  # fmt: skip
    assert big.data == bytes([0x12, 0xFF, 0x00])


@pytest.mark.parametrize(
    ("encoding", "red_at"),
    [("bayer_rggb8", (0, 0)), ("bayer_bggr8", (1, 1)), ("bayer_grbg8", (0, 1)),
     ("bayer_gbrg8", (1, 0))],
)  # fmt: skip
def test_a_bayer_mosaic_with_only_its_red_sites_lit_demosaics_to_red(
    encoding: str, red_at: tuple[int, int]
) -> None:
    mosaic = np.zeros((8, 8), np.uint8)
    mosaic[red_at[0] :: 2, red_at[1] :: 2] = 200
    pixels = convert_image(encoding=encoding, width=8, height=8, step=8, data=mosaic.tobytes())
    rgb = np.frombuffer(pixels.data, np.uint8).reshape(8, 8, 3)
    assert pixels.encoding == "rgb8"
    np.testing.assert_array_equal(rgb[3, 3], [200, 0, 0])


def test_a_compressed_colour_frame_becomes_rgb() -> None:
    bgr = np.zeros((4, 6, 3), np.uint8)
    bgr[..., 0] = 255  # blue in OpenCV's order
    ok, png = cv2.imencode(".png", bgr)
    assert ok
    pixels = decode_compressed(format_name="bgr8; png compressed", data=png.tobytes())
    assert (pixels.encoding, pixels.width, pixels.height) == ("rgb8", 6, 4)
    np.testing.assert_array_equal(np.frombuffer(pixels.data, np.uint8)[:3], [0, 0, 255])


def test_an_rgba_frame_is_written_with_its_own_row_length(tmp_path: Path) -> None:
    from lbds.dataset.importers.output import ImportWriter
    from lbds.schemas.images import image_array
    from lbds.schemas.recording.reader import Recording

    rgba = np.arange(2 * 3 * 4, dtype=np.uint8).reshape(2, 3, 4)
    pixels = convert_image(encoding="rgba8", width=3, height=2, step=12, data=rgba.tobytes())
    writer = ImportWriter(tmp_path / "rgba.mcap", 0.01)
    writer.image(pixels, log_time_ns=1, stamp_ns=1, topic="/cam")
    writer.drain()  # the writer thread has written it
    writer.writer.close()
    with Recording(tmp_path / "rgba.mcap") as rec:
        (item,) = list(rec.messages(["/camera/image_raw"]))
    assert item.message.step == 12
    np.testing.assert_array_equal(image_array(item.message), rgba[..., :3])


def test_a_write_that_fails_on_the_writer_thread_is_raised_by_the_next_call(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from lbds.dataset.importers.codecs import ImuSample
    from lbds.dataset.importers.output import ImportWriter
    from lbds.schemas.errors import OutputError

    writer = ImportWriter(tmp_path / "full.mcap", 0.01)

    def full(*args: Any, **kwargs: Any) -> None:
        raise OutputError(f"no space left on {tmp_path}")

    monkeypatch.setattr(writer.writer, "write", full)
    sample = ImuSample(1, (0.0, 0.0, 0.0), (0.0, 0.0, 9.8), (0.0, 0.0, 0.0, 0.0))
    with pytest.raises(OutputError, match="no space left on"):
        for k in range(100):  # the writer thread fails on the first; a later call says so
            writer.imu(sample, log_time_ns=k + 1, topic="/imu")
    with pytest.raises(OutputError, match="no space left on"):
        writer.drain()
    writer.abort()  # does not hang, does not raise


class _Msg:
    def __init__(self, **fields: Any) -> None:
        self.__dict__.update(fields)


def _header(ns: int, frame: str = "world") -> _Msg:
    return _Msg(stamp=_Msg(sec=ns // 10**9, nanosec=ns % 10**9), frame_id=frame)


def test_odometry_and_transforms_give_the_pose_of_their_child_frame() -> None:
    p, q = _Msg(x=1.0, y=2.0, z=3.0), _Msg(x=0.0, y=0.0, z=0.6, w=0.8)
    odometry = _Msg(header=_header(5_000_000_123), child_frame_id="robot",
                    pose=_Msg(pose=_Msg(position=p, orientation=q)))  # fmt: skip
    pose = pose_sample(odometry, "nav_msgs/msg/Odometry")
    assert (pose.stamp_ns, pose.body, pose.position) == (5_000_000_123, "robot", (1.0, 2.0, 3.0))
    assert pose.orientation_xyzw == pytest.approx((0.0, 0.0, 0.6, 0.8))
    unnormed = _Msg(x=0.0, y=0.0, z=3.0, w=4.0)
    transform = _Msg(header=_header(7), child_frame_id="cam",
                     transform=_Msg(translation=p, rotation=unnormed))  # fmt: skip
    with pytest.raises(InputError, match=r"orientation has length 5\.000, not 1"):
        pose_sample(transform, "geometry_msgs/msg/TransformStamped")


def test_a_ros1_camera_info_gives_the_camera_fields() -> None:
    k = [458.0, 0, 367.0, 0, 457.0, 248.0, 0, 0, 1]
    info = _Msg(width=752, height=480, distortion_model="plumb_bob", K=k,
                D=[-0.28, 0.07, 2e-4, 2e-5, 0.0])  # fmt: skip
    record = camera_info_calibration(info)
    assert record["lens_model"] == "radtan" and record["image_size"] == [752, 480]
    assert record["camera_matrix"][1] == [0.0, 457.0, 248.0]
    info.distortion_model = "rational_polynomial"
    info.D = [-0.28, 0.07, 2e-4, 2e-5, 0.0, 0.01, 0.0, 0.0]
    with pytest.raises(InputError, match="'rational_polynomial' with 8 coefficients"):
        camera_info_calibration(info)


def test_euroc_sensor_files_give_the_camera_and_the_imu_rotation() -> None:
    camera = read_sensor_yaml(EUROC / "cam0_sensor.yaml")  # "%YAML:1.0" first line
    imu = read_sensor_yaml(EUROC / "imu0_sensor.yaml")
    record = camera_calibration(camera, imu, EUROC)
    assert record["camera_matrix"] == [[458.654, 0.0, 367.215], [0.0, 457.296, 248.375],
                                       [0.0, 0.0, 1.0]]  # fmt: skip
    assert record["lens_model"] == "radtan" and len(record["distortion"]) == 4
    assert record["image_size"] == [752, 480]
    t_bs = np.asarray(camera["T_BS"]["data"]).reshape(4, 4)
    np.testing.assert_allclose(record["T_BS_camera"], t_bs)
    # the IMU is the body frame: a rate ω_B is R_BSᵀ ω_B in camera axes
    np.testing.assert_allclose(record["R_camera_imu"], t_bs[:3, :3].T)
    assert abs(np.asarray(record["R_camera_imu"])[0, 1] - 0.999557249008) < 1e-12


# --- bad inputs --------------------------------------------------------------------------------


def _bag(
    path: Path, topics: dict[str, str], *, encoding: str = "mono8", imu_stamps: int = 2
) -> Path:
    """A ROS 2 sqlite3 bag with two messages on each of ``topics`` (name → type), ``imu_stamps``
    on an Imu topic (every second one stamped as its predecessor from the third on)."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    types = store.types
    with Writer(path, version=9) as writer:
        for name, type_name in topics.items():
            connection = writer.add_connection(name, type_name, typestore=store)
            is_imu = type_name.endswith("Imu")
            for k in range(imu_stamps if is_imu else 2):
                ns = 1_000_000_000 + k * 50_000_000
                stamped = k - 1 if is_imu and k >= 2 and k % 2 == 1 else k
                head = types["std_msgs/msg/Header"](
                    stamp=types["builtin_interfaces/msg/Time"](sec=1, nanosec=stamped * 50_000_000),
                    frame_id="x",
                )
                if type_name == "sensor_msgs/msg/Image":
                    message = types[type_name](header=head, height=2, width=4, encoding=encoding,
                                               is_bigendian=0, step=8,
                                               data=np.zeros(16, np.uint8))  # fmt: skip
                else:
                    v3 = types["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
                    message = types[type_name](
                        header=head,
                        orientation=types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0,
                                                                          w=1.0),
                        orientation_covariance=np.zeros(9), angular_velocity=v3,
                        angular_velocity_covariance=np.zeros(9), linear_acceleration=v3,
                        linear_acceleration_covariance=np.zeros(9),
                    )  # fmt: skip
                writer.write(connection, ns, store.serialize_cdr(message, type_name))
    return path


def test_an_unknown_image_encoding_is_one_line(
    tmp_path: Path,
    import_refused: Callable[..., str],
) -> None:
    bag = _bag(tmp_path / "yuv", {"/cam/image": "sensor_msgs/msg/Image"}, encoding="yuv422")
    out = tmp_path / "out.mcap"
    line = import_refused(bag, "--out", out, "--exposure", "0.01")
    assert line == (
        f"lbds: error: {bag}: /cam/image: image encoding 'yuv422' is not one lbds import reads "
        f"({ENCODINGS})"
    )
    assert not out.exists() and not list(tmp_path.glob(".out.mcap.*"))  # nothing left behind


def test_a_bag_without_an_image_topic_is_one_line(
    tmp_path: Path,
    import_refused: Callable[..., str],
) -> None:
    bag = _bag(tmp_path / "imu_only", {"/imu": "sensor_msgs/msg/Imu"})
    line = import_refused(bag, "--out", tmp_path / "out.mcap", "--exposure", "0.01")
    assert line == (
        f"lbds: error: {bag}: no image topic (sensor_msgs/msg/Image or "
        "sensor_msgs/msg/CompressedImage); it has /imu (sensor_msgs/msg/Imu)"
    )


def test_two_imu_topics_without_imu_is_one_line_and_imu_chooses(
    tmp_path: Path,
    import_refused: Callable[..., str],
) -> None:
    topics = {"/cam/image": "sensor_msgs/msg/Image", "/imu1": "sensor_msgs/msg/Imu",
              "/imu0": "sensor_msgs/msg/Imu"}  # fmt: skip
    bag = _bag(tmp_path / "two_imus", topics)
    line = import_refused(bag, "--out", tmp_path / "out.mcap", "--exposure", "0.01")
    assert line == f"lbds: error: {bag}: 2 IMU topics (/imu0, /imu1); choose one with --imu TOPIC"
    summary = import_recording(
        bag, out=tmp_path / "one.mcap", exposure_s=0.01, choice=TopicChoice(imu="/imu1")
    )
    assert summary.topics == {"image": "/cam/image", "imu": "/imu1"}
    assert summary.counts == {"/camera/image_raw": 2, "/camera/frame_info": 2, "/imu/data": 2}
    assert any("no camera calibration" in note for note in summary.notes)


def test_a_missing_exposure_and_a_wrong_topic_type_are_refused(tmp_path: Path) -> None:
    bag = _bag(tmp_path / "bag", {"/cam/image": "sensor_msgs/msg/Image",
                                  "/imu": "sensor_msgs/msg/Imu"})  # fmt: skip
    with pytest.raises(ConfigError, match="does not state the camera's exposure") as no_exposure:
        import_recording(bag, out=tmp_path / "a.mcap", exposure_s=None)
    assert no_exposure.value.remedy == "exposure_s"  # the CLI adds "with --exposure SECONDS"
    with pytest.raises(ConfigError, match=r"^/cam/image is a sensor_msgs/msg/Image in ") as wrong:
        import_recording(
            bag, out=tmp_path / "a.mcap", exposure_s=0.01, choice=TopicChoice(imu="/cam/image")
        )
    assert wrong.value.parameter == "imu"  # the CLI puts "--imu " in front
    with pytest.raises(InputError, match="neither a ROS 1 bag"):
        import_recording(tmp_path, out=tmp_path / "a.mcap", exposure_s=0.01)


def test_a_repeated_imu_stamp_leaves_the_timeline_strictly_increasing(tmp_path: Path) -> None:
    from lbds.dataset.timeline import read_timeline

    topics = {"/cam/image": "sensor_msgs/msg/Image", "/imu": "sensor_msgs/msg/Imu"}
    bag = _bag(tmp_path / "bag", topics, imu_stamps=6)  # stamps 0, 1, 2, 2, 4, 4 × 50 ms
    out = tmp_path / "imported.mcap"
    import_recording(bag, out=out, exposure_s=0.01)
    sync = {
        "time_origin_ns": 1_000_000_000,
        "clocks": {"camera": {"rate": 1.0, "offset_s": -1.0}},
        "camera": {"exposure_s": 0.01, "exposure_start_offset_s": 0.0},
        "quality": {"rotation_source": "/imu/data"},
    }
    imu = read_timeline(out, sync).motion["imu_data"]
    np.testing.assert_allclose(imu["t"], [0.0, 0.05, 0.1, 0.2], atol=1e-9)
    assert imu["angular_velocity_rad_s"].shape == (4, 3)


def test_a_camera_info_without_calibration_asks_for_a_calibration_file(
    tmp_path: Path, import_refused: Callable[..., str]
) -> None:
    """The library says what to give in its words and marks the remedy; lbds import names its
    option after it, through the bag's wrapping of the message's error."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    types = store.types
    bag = tmp_path / "uncalibrated"
    with Writer(bag, version=9) as writer:
        image = writer.add_connection("/cam/image", "sensor_msgs/msg/Image", typestore=store)
        info = writer.add_connection("/cam/info", "sensor_msgs/msg/CameraInfo", typestore=store)
        for k in range(2):
            head = types["std_msgs/msg/Header"](
                stamp=types["builtin_interfaces/msg/Time"](sec=1, nanosec=k * 50_000_000),
                frame_id="x",
            )
            ns = 1_000_000_000 + k * 50_000_000
            pixels = types["sensor_msgs/msg/Image"](header=head, height=2, width=4,
                                                    encoding="mono8", is_bigendian=0, step=4,
                                                    data=np.zeros(8, np.uint8))  # fmt: skip
            zero = types["sensor_msgs/msg/CameraInfo"](
                header=head, height=2, width=4, distortion_model="plumb_bob", d=np.zeros(5),
                k=np.zeros(9), r=np.zeros(9), p=np.zeros(12), binning_x=0, binning_y=0,
                roi=types["sensor_msgs/msg/RegionOfInterest"](
                    x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
                ),
            )  # fmt: skip
            writer.write(image, ns, store.serialize_cdr(pixels, "sensor_msgs/msg/Image"))
            writer.write(info, ns, store.serialize_cdr(zero, "sensor_msgs/msg/CameraInfo"))
    with pytest.raises(InputError, match="holds no calibration") as caught:
        import_recording(bag, out=tmp_path / "a.mcap", exposure_s=0.01)
    assert caught.value.remedy == "calibration"
    line = import_refused(bag, "--out", tmp_path / "a.mcap", "--exposure", "0.01")
    assert line.startswith(f"lbds: error: {bag}: /cam/info: CameraInfo holds no calibration")
    assert line.endswith("; give a calibration file with --calibration FILE"), line
