"""``lbds import`` validates what it takes (issue 23, rows G–N): a frame size that changes or is
0 × 0, stamps that repeat or go back, NaN / infinite / impossible IMU rates and mocap positions,
a zero ``CameraInfo`` with a calibration file given, ``.gcsv`` times that are no times, a stamp
beyond what a recording holds, a "video" that is not one. Each refusal is one line and exit 1,
the inputs unchanged and nothing left beside the output; each drop is counted in the summary
and in the run record's ``imported_dropped``. Every input is a few generated samples."""

import hashlib
import subprocess
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import yaml

from lbds.dataset.importers import import_recording
from lbds.dataset.importers.checks import BAD_VALUES, MAX_STAMP_NS, REPEATED
from lbds.schemas.errors import InputError
from lbds.schemas.recording.reader import Recording
from lbds.schemas.topics import META_CALIBRATION, META_RUN

LBDS = str(Path(sys.executable).with_name("lbds"))
IMAGE, IMU, INFO = "sensor_msgs/msg/Image", "sensor_msgs/msg/Imu", "sensor_msgs/msg/CameraInfo"
T0 = 1_000_000_000
CAMERA = {"camera_matrix": [[100.0, 0.0, 2.0], [0.0, 100.0, 1.0], [0.0, 0.0, 1.0]],
          "distortion": [], "lens_model": "pinhole"}  # fmt: skip


def _digest(path: Path) -> str:
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
    digest = hashlib.sha256()
    for file in files:
        digest.update(str(file).encode() + file.read_bytes())
    return digest.hexdigest()


@pytest.fixture
def refused(import_refused: Callable[..., str], tmp_path: Path) -> Callable[..., str]:
    """``lbds import SOURCE --out OUT --exposure 0.01 ARGS``: exit 1, one line on stderr; the
    source unchanged and no file left beside ``OUT``."""

    def run(source: Path, *args: str | Path) -> str:
        before = _digest(source)
        listing = sorted(tmp_path.rglob("*"))
        out = tmp_path / "out.mcap"
        line = import_refused(source, "--out", out, "--exposure", "0.01", *args)
        assert "\n" not in line, line
        assert _digest(source) == before
        assert sorted(tmp_path.rglob("*")) == listing  # no out.mcap, no .partial
        return line.removeprefix("lbds: error: ")

    return run


def _bag(
    path: Path,
    *,
    frames: Sequence[tuple[int, int, int]] = ((T0, 4, 2), (T0 + 50_000_000, 4, 2)),
    imu: Sequence[tuple[int, tuple[float, float, float]]] = (),
    camera_k: Sequence[float] | None = None,
) -> Path:
    """A ROS 2 sqlite3 bag: mono8 ``/cam/image`` frames (stamp, width, height), ``/imu``
    samples (stamp, rates; acceleration 9.8 m/s² up) and, with ``camera_k``, a ``/cam/info``."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    t = store.types

    def head(ns: int) -> Any:
        stamp = t["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
        return t["std_msgs/msg/Header"](stamp=stamp, frame_id="x")

    def v3(x: float, y: float, z: float) -> Any:
        return t["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)

    with Writer(path, version=9) as writer:
        image = writer.add_connection("/cam/image", IMAGE, typestore=store)
        for k, (ns, width, height) in enumerate(frames):
            message = t[IMAGE](header=head(ns), height=height, width=width, encoding="mono8",
                               is_bigendian=0, step=width,
                               data=np.full(width * height, k, np.uint8))  # fmt: skip
            writer.write(image, T0 + k * 50_000_000, store.serialize_cdr(message, IMAGE))
        if imu:
            connection = writer.add_connection("/imu", IMU, typestore=store)
        for k, (ns, rates) in enumerate(imu):
            message = t[IMU](
                header=head(ns),
                orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
                orientation_covariance=np.zeros(9), angular_velocity=v3(*rates),
                angular_velocity_covariance=np.zeros(9), linear_acceleration=v3(0.0, 0.0, 9.8),
                linear_acceleration_covariance=np.zeros(9),
            )  # fmt: skip
            writer.write(connection, T0 + k * 5_000_000, store.serialize_cdr(message, IMU))
        if camera_k is not None:
            info = writer.add_connection("/cam/info", INFO, typestore=store)
            message = t[INFO](
                header=head(T0), height=2, width=4, distortion_model="plumb_bob", d=np.zeros(5),
                k=np.asarray(camera_k, np.float64), r=np.zeros(9), p=np.zeros(12), binning_x=0,
                binning_y=0, roi=t["sensor_msgs/msg/RegionOfInterest"](
                    x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
            )  # fmt: skip
            writer.write(info, T0, store.serialize_cdr(message, INFO))
    return path


def _imu_rows(n: int, bad: dict[int, tuple[float, float, float]] | None = None) -> list[Any]:
    rows = [(T0 + k * 5_000_000, (0.1, 0.0, 0.0)) for k in range(n)]
    for k, rates in (bad or {}).items():
        rows[k] = (rows[k][0], rates)
    return rows


def _asl(path: Path, *, imu: list[str] | None = None, poses: list[str] | None = None) -> Path:
    """An ASL folder: cam0 (two 4 × 2 PNG frames), and imu0 / vicon0 with these data rows."""
    (path / "cam0" / "data").mkdir(parents=True)
    rows = ["#timestamp [ns],filename"]
    for k in range(2):
        name = f"{T0 + k * 50_000_000}.png"
        cv2.imwrite(str(path / "cam0" / "data" / name), np.full((2, 4), 10 * k, np.uint8))
        rows.append(f"{T0 + k * 50_000_000},{name}")
    (path / "cam0" / "data.csv").write_text("\n".join(rows) + "\n")
    if imu is not None:
        (path / "imu0").mkdir()
        head = "#timestamp [ns],w_x [rad s^-1],w_y,w_z,a_x [m s^-2],a_y,a_z"
        (path / "imu0" / "data.csv").write_text("\n".join([head, *imu]) + "\n")
    if poses is not None:
        (path / "vicon0").mkdir()
        head = "#timestamp [ns],p_x [m],p_y,p_z,q_w [],q_x,q_y,q_z"
        (path / "vicon0" / "data.csv").write_text("\n".join([head, *poses]) + "\n")
    return path


# --- G: frames ---------------------------------------------------------------------------------


def test_a_frame_size_that_changes_mid_stream_is_one_line(
    tmp_path: Path, refused: Callable[..., str]
) -> None:
    frames = ((T0, 4, 2), (T0 + 50_000_000, 4, 2), (T0 + 100_000_000, 6, 2))
    bag = _bag(tmp_path / "bag", frames=frames)
    assert refused(bag) == (
        f"{bag}: /cam/image: frame 3 is 6×2 pixels, the frames before it 4×2; a camera stream "
        "keeps one image size"
    )


def test_a_frame_of_no_pixels_is_one_line(tmp_path: Path, refused: Callable[..., str]) -> None:
    bag = _bag(tmp_path / "bag", frames=((T0, 0, 0), (T0 + 50_000_000, 0, 0)))
    assert refused(bag) == f"{bag}: /cam/image: frame 1 is 0×0 pixels; a frame has at least one"


@pytest.mark.parametrize("stamp", [0, T0])
def test_frames_of_one_stamp_are_one_line(
    tmp_path: Path, refused: Callable[..., str], stamp: int
) -> None:
    bag = _bag(tmp_path / "bag", frames=((stamp, 4, 2), (stamp, 4, 2), (stamp, 4, 2)))
    s = f"{stamp / 1e9:.9f}"
    assert refused(bag) == (
        f"{bag}: /cam/image: frame 2: its stamp {s} s is the same as the previous frame's ({s} "
        "s); a stream's stamps must increase (a clock that does not run, or samples out of order)"
    )


# --- H, I: IMU samples -------------------------------------------------------------------------


def test_nan_infinite_and_impossible_rates_are_dropped_and_counted(tmp_path: Path) -> None:
    bad = {3: (float("nan"), 0.0, 0.0), 5: (0.0, float("inf"), 0.0), 7: (1e300, 0.0, 0.0),
           8: (0.0, 0.0, 1.1e3)}  # fmt: skip
    rows = _imu_rows(20, bad)
    rows[10] = (rows[9][0], rows[10][1])  # a repeated stamp: dropped too
    out = tmp_path / "out.mcap"
    summary = import_recording(_bag(tmp_path / "bag", imu=rows), out=out, exposure_s=0.01)
    assert summary.counts["/imu/data"] == 15
    assert summary.notes[:2] == [
        f"/imu: 4 of 20 IMU samples dropped: {BAD_VALUES['imu']}",
        f"/imu: 1 of 20 IMU samples dropped: {REPEATED}",
    ]
    with Recording(out) as rec:
        run = rec.metadata()[META_RUN]
        rates = [m.message.angular_velocity.x for m in rec.messages(["/imu/data"])]
    assert run["imported_dropped"] == {"/imu": {BAD_VALUES["imu"]: 4, REPEATED: 1}}
    assert rates == [0.1] * 15


def test_a_stream_of_mostly_bad_rates_is_one_line(
    tmp_path: Path, refused: Callable[..., str]
) -> None:
    rows = _imu_rows(10, {k: (float("nan"), 0.0, 0.0) for k in range(6)})
    bag = _bag(tmp_path / "bag", imu=rows)
    assert (
        refused(bag)
        == f"{bag}: /imu: 6 of 10 IMU samples dropped, 6 for {BAD_VALUES['imu']}; too few are left "
        "to import"
    )


@pytest.mark.parametrize("stamp", [0, T0])
def test_imu_samples_of_one_stamp_are_one_line(
    tmp_path: Path, refused: Callable[..., str], stamp: int
) -> None:
    bag = _bag(tmp_path / "bag", imu=[(stamp, rates) for _, rates in _imu_rows(8)])
    assert refused(bag) == (
        f"{bag}: /imu: 7 of 8 IMU samples dropped, 7 for {REPEATED}; too few are left to import"
    )


def test_a_drop_is_a_note_of_the_summary_not_a_warning_beside_it(tmp_path: Path) -> None:
    bag = _bag(tmp_path / "bag", imu=_imu_rows(10, {2: (float("nan"), 0.0, 0.0)}))
    done = subprocess.run(
        [LBDS, "import", bag, "--out", tmp_path / "out.mcap", "--exposure", "0.01"],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    notes = " ".join(done.stderr.split())
    assert f"note: /imu: 1 of 10 IMU samples dropped: {BAD_VALUES['imu']}" in notes
    assert "WARNING" not in done.stderr and done.stderr.count("note: ") == 3  # no calibration


def test_an_imu_clock_running_backwards_is_one_line(
    tmp_path: Path, refused: Callable[..., str]
) -> None:
    rows = [(2 * 10**18 - ns, rates) for ns, rates in _imu_rows(10)]
    bag = _bag(tmp_path / "bag", imu=rows)
    assert refused(bag) == (
        f"{bag}: /imu: IMU sample 2: its stamp {rows[1][0] / 1e9:.9f} s is before the previous "
        f"IMU sample's ({rows[0][0] / 1e9:.9f} s); a stream's stamps must increase (a clock "
        "running backwards, or samples out of order)"
    )


def test_asl_rates_that_are_no_numbers_are_dropped_and_counted(tmp_path: Path) -> None:
    rows = [f"{T0 + k * 5_000_000},0.1,0,0,0,0,9.8" for k in range(12)]
    rows[2] = f"{T0 + 10_000_000},nan,0,0,0,0,9.8"
    rows[4] = f"{T0 + 20_000_000},0,0,0,inf,0,9.8"
    rows[6] = f"{T0 + 30_000_000},0,0,0,0,0,2e4"  # 2000 g
    summary = import_recording(
        _asl(tmp_path / "asl", imu=rows), out=tmp_path / "out.mcap", exposure_s=0.01
    )
    assert summary.counts["/imu/data"] == 9
    assert summary.notes[0] == f"imu0: 3 of 12 IMU samples dropped: {BAD_VALUES['imu']}"


# --- J: poses ----------------------------------------------------------------------------------


def test_nan_mocap_positions_are_dropped_and_counted_and_all_nan_is_refused(
    tmp_path: Path, refused: Callable[..., str]
) -> None:
    rows = [f"{T0 + k * 10_000_000},1,2,3,1,0,0,0" for k in range(8)]
    rows[1] = f"{T0 + 10_000_000},nan,2,3,1,0,0,0"
    rows[2] = f"{T0 + 20_000_000},1,2,3,nan,nan,nan,nan"
    summary = import_recording(
        _asl(tmp_path / "asl", poses=rows), out=tmp_path / "ok.mcap", exposure_s=0.01
    )
    assert summary.counts["/mocap/frame"] == 6
    assert summary.notes[0] == f"vicon0: 2 of 8 poses dropped: {BAD_VALUES['pose']}"
    (tmp_path / "ok.mcap").unlink()
    nan = [f"{T0 + k * 10_000_000},nan,nan,nan,1,0,0,0" for k in range(4)]
    asl = _asl(tmp_path / "all_nan", poses=nan)
    assert (
        refused(asl)
        == f"{asl}: vicon0: 4 of 4 poses dropped, 4 for {BAD_VALUES['pose']}; too few are left to "
        "import"
    )


# --- K: a zero CameraInfo and a calibration file -----------------------------------------------


def test_a_calibration_file_takes_the_place_of_a_zero_camera_info(
    tmp_path: Path, refused: Callable[..., str]
) -> None:
    bag = _bag(tmp_path / "bag", camera_k=[0.0] * 9)
    given = tmp_path / "camera.yaml"
    given.write_text(yaml.safe_dump(CAMERA))
    out = tmp_path / "ok.mcap"
    summary = import_recording(bag, out=out, exposure_s=0.01, calibration_file=given)
    assert "camera.yaml's camera fields used" in " ".join(summary.notes)
    with Recording(out) as rec:
        record = rec.metadata()[META_CALIBRATION]
    assert record["camera_matrix"] == CAMERA["camera_matrix"] and record["image_size"] == [4, 2]
    out.unlink()
    rotation_only = tmp_path / "rig.yaml"
    rotation_only.write_text(yaml.safe_dump({"R_camera_imu": np.eye(3).tolist()}))
    assert refused(bag, "--calibration", rotation_only) == (
        f"--calibration {rotation_only}: no camera_matrix to take the place of the source's "
        f"unusable calibration ({bag}: /cam/info: CameraInfo holds no calibration (K "
        f"{[0.0] * 9}, 4×2))"
    )


# --- L, M: a video's gyro log and a file that is no video --------------------------------------


def _clip(folder: Path, rows: Sequence[str], *, fields: Sequence[str] = ()) -> Path:
    """A 5-frame 32 × 24 Matroska clip with a ``.gcsv`` of ``rows`` beside it."""
    folder.mkdir()
    video = folder / "clip.mkv"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, (32, 24),
                             isColor=False)  # fmt: skip
    for k in range(5):
        writer.write(np.full((24, 32), 40 * k, np.uint8))
    writer.release()
    head = ["GYROFLOW IMU LOG", "version,1.3", "orientation,XYZ", *fields, "tscale,0.001",
            "gscale,0.001", "t,gx,gy,gz"]  # fmt: skip
    video.with_suffix(".gcsv").write_text("\n".join([*head, *rows]) + "\n")
    return video


@pytest.mark.parametrize("t", ["nan", "inf", "-inf", "1e25"])
def test_a_gcsv_time_that_is_no_time_is_one_line_naming_the_line(
    tmp_path: Path, refused: Callable[..., str], t: str
) -> None:
    video = _clip(tmp_path / "clip", ["0,1,2,3", "10,1,2,3", f"{t},1,2,3", "30,1,2,3"])
    line = refused(video)
    assert line.startswith(f"{video.with_suffix('.gcsv')}: line 9: t {t} is no time a recording")


@pytest.mark.parametrize(
    ("field", "value", "meaning"),
    [("timestamp", v, "UNIX seconds from 1970 to 2038") for v in ("nan", "inf", "1e25", "-5")]
    + [("frame_readout_time", v, "ms from 0 to 1000") for v in ("nan", "-inf")],
)
def test_a_gcsv_header_time_that_is_no_time_is_one_line(
    tmp_path: Path, refused: Callable[..., str], field: str, value: str, meaning: str
) -> None:
    video = _clip(tmp_path / "clip", ["0,1,2,3", "10,1,2,3"], fields=[f"{field},{value}"])
    assert refused(video) == (
        f"{video.with_suffix('.gcsv')}: {field} '{value}' is not a time in {meaning}"
    )


def test_gcsv_rates_that_are_no_numbers_are_dropped_and_counted(tmp_path: Path) -> None:
    rows = [f"{10 * k},1,2,3" for k in range(40)]
    rows[5], rows[6] = "50,nan,2,3", "60,1,1e300,3"
    video = _clip(tmp_path / "clip", rows)
    summary = import_recording(video, out=tmp_path / "out.mcap", exposure_s=0.01)
    assert summary.counts["/imu/data"] == 38 and summary.counts["/camera/image_raw"] == 5
    assert summary.notes[0] == f"clip.gcsv: 2 of 40 IMU samples dropped: {BAD_VALUES['imu']}"


@pytest.mark.parametrize("suffix", [".mp4", ".mkv"])
def test_a_file_that_is_no_video_is_one_line_without_ffmpegs_warnings(
    tmp_path: Path, refused: Callable[..., str], suffix: str
) -> None:
    video = _clip(tmp_path / "clip", ["0,1,2,3", "10,1,2,3"])
    fake = video.with_suffix(suffix)
    video.unlink()
    fake.write_text("hello, not a video\n")
    assert refused(fake) == (
        f"{fake}: not a video: its first bytes are no MP4 / QuickTime, Matroska / WebM, AVI, "
        "MPEG-TS or MXF container"
    )


def test_a_truncated_video_is_one_line_without_ffmpegs_warnings(
    tmp_path: Path, refused: Callable[..., str]
) -> None:
    video = _clip(tmp_path / "clip", ["0,1,2,3", "10,1,2,3"])
    video.write_bytes(video.read_bytes()[:60])  # its EBML header begun, no more
    assert refused(video) == f"{video}: OpenCV (FFmpeg) cannot open it as a video"


# --- N: a stamp beyond what a recording holds --------------------------------------------------


@pytest.mark.parametrize("stamp", [str(2**64), str(MAX_STAMP_NS + 1), "-5", "1e9"])
def test_an_imu_csv_stamp_beyond_a_recordings_is_one_line_naming_the_line(
    tmp_path: Path, refused: Callable[..., str], stamp: str
) -> None:
    rows = [f"{T0},0,0,0,0,0,9.8", f"{stamp},0,0,0,0,0,9.8"]
    asl = _asl(tmp_path / "asl", imu=rows)
    line = refused(asl)
    where = f"{asl / 'imu0' / 'data.csv'}: line 3"
    if stamp == "1e9":
        assert line == f"{where}: timestamp '1e9' is not an integer of ns"
    else:
        assert line == (
            f"{where}: stamp {stamp} ns is outside what a recording holds (0 to {MAX_STAMP_NS} "
            "ns, 1970 to 2038)"
        )


def test_the_library_refuses_in_the_same_words(tmp_path: Path) -> None:
    rows = [(2 * 10**18 - ns, rates) for ns, rates in _imu_rows(4)]
    with pytest.raises(InputError, match=r"IMU sample 2: its stamp .* is before the previous"):
        import_recording(_bag(tmp_path / "bag", imu=rows), out=tmp_path / "o.mcap", exposure_s=0.01)
    assert not list(tmp_path.glob("*.mcap")) and not list(tmp_path.glob(".o.mcap*"))


def test_a_nan_pose_message_is_kept_for_the_checks_to_drop_and_a_long_quaternion_refused() -> None:
    from lbds.dataset.importers.checks import pose_values_ok
    from lbds.dataset.importers.codecs import pose_sample

    class Msg:
        def __init__(self, **fields: Any) -> None:
            self.__dict__.update(fields)

    def message(q: tuple[float, float, float, float]) -> Any:
        head = Msg(stamp=Msg(sec=1, nanosec=0), frame_id="world")
        pose = Msg(position=Msg(x=1.0, y=2.0, z=3.0),
                   orientation=Msg(x=q[0], y=q[1], z=q[2], w=q[3]))  # fmt: skip
        return Msg(header=head, pose=pose)

    nan = pose_sample(message((0.0, 0.0, float("nan"), 1.0)), "geometry_msgs/msg/PoseStamped")
    assert not pose_values_ok(nan)
    unit = pose_sample(message((0.0, 0.0, 0.6, 0.8)), "geometry_msgs/msg/PoseStamped")
    assert pose_values_ok(unit)
    with pytest.raises(InputError, match=r"orientation has length 2\.000, not 1"):
        pose_sample(message((0.0, 0.0, 0.0, 2.0)), "geometry_msgs/msg/PoseStamped")
