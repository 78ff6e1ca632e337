"""ASL / EuRoC dataset folders as an import source.

The layout (Burri et al., "The EuRoC micro aerial vehicle datasets", IJRR 2016): one folder per
sensor (in ``SOURCE`` or ``SOURCE/mav0``), each with ``data.csv`` and ``sensor.yaml``:

* a camera: ``cam0/data.csv`` rows ``timestamp [ns], filename`` and the images in ``cam0/data/``;
  its ``sensor.yaml`` holds ``intrinsics`` ``[fu, fv, cu, cv]``, ``distortion_model``
  (``radial-tangential`` → ``radtan``, ``equidistant`` → ``fisheye``),
  ``distortion_coefficients``, ``resolution``, ``rate_hz`` and ``T_BS`` (sensor → body);
* an IMU: ``imu0/data.csv`` rows ``timestamp [ns], w_x, w_y, w_z [rad/s], a_x, a_y, a_z [m/s²]``;
* a pose: ``vicon0`` or ``state_groundtruth_estimate0`` rows ``timestamp [ns], p_x, p_y, p_z
  [m], q_w, q_x, q_y, q_z, …`` (the body's pose in the world frame).

Kinds are told by the CSV header, streams named by their folder (``TopicChoice(image="cam0")``). The
calibration record: the camera's fields, ``T_BS_camera`` and ``T_BS_imu`` (4 × 4) and
``R_camera_imu = R_BS_cameraᵀ · R_BS_imu`` (IMU axes → camera axes). An ASL folder has one clock
and no receive times: a sample's timestamp is both its device and its host time.
"""

import csv
import heapq
import logging
import math
from collections.abc import Iterator
from pathlib import Path
from types import TracebackType
from typing import Any, Self

import numpy as np
import yaml

from lbds.dataset.importers.checks import check_stamp
from lbds.dataset.importers.codecs import ImuSample, PoseSample, decode_compressed
from lbds.dataset.importers.output import DEFAULT_BODY
from lbds.dataset.importers.sources import Event, TopicChoice
from lbds.dataset.importers.topics import Role, choose
from lbds.schemas.errors import InputError

log = logging.getLogger(__name__)

CAMERA, IMU, POSE = "asl camera (data.csv + data/)", "asl imu (data.csv)", "asl pose (data.csv)"
IMAGE_ROLE = Role("image", "image", (CAMERA,), True)
IMU_ROLE = Role("IMU", "imu", (IMU,))
POSE_ROLE = Role("pose", "pose", (POSE,))
#: A sensor.yaml's camera fields (its intrinsics and lens).
_CAMERA_FIELDS = ("intrinsics", "distortion_model", "distortion_coefficients")
_LENSES = {"radial-tangential": "radtan", "radtan": "radtan", "equidistant": "fisheye"}


def asl_root(path: Path) -> Path | None:
    """The folder holding the sensor folders (``path`` or ``path/mav0``), None if neither does."""
    for root in (path, path / "mav0"):
        if root.is_dir() and any((d / "data.csv").is_file() for d in root.iterdir() if d.is_dir()):
            return root
    return None


def _header(csv_path: Path) -> list[str]:
    with csv_path.open() as f:
        first = f.readline().lstrip("#").strip()
    return [column.strip().split(" ")[0].lower() for column in first.split(",")]


def stream_kind(folder: Path) -> str | None:
    """:data:`CAMERA`, :data:`IMU` or :data:`POSE` by the CSV header, None for another sensor."""
    columns = _header(folder / "data.csv")
    if "filename" in columns and (folder / "data").is_dir():
        return CAMERA
    if len(columns) >= 7 and columns[1].startswith("w_") and columns[4].startswith("a_"):
        return IMU
    if len(columns) >= 8 and columns[1].startswith("p_") and columns[4].startswith("q_"):
        return POSE
    return None


def read_sensor_yaml(path: Path) -> dict[str, Any]:
    """A ``sensor.yaml`` (its OpenCV ``%YAML:1.0`` first line allowed), {} when there is none.

    Raises:
        InputError: it exists but is not a YAML mapping.
    """
    if not path.is_file():
        return {}
    text = path.read_text()
    if text.startswith("%YAML:"):
        text = text.split("\n", 1)[1] if "\n" in text else ""
    try:
        record = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise InputError(f"{path}: not a sensor.yaml ({' '.join(str(err).split())})") from err
    if not isinstance(record, dict):
        raise InputError(f"{path}: a sensor.yaml holds a mapping of fields")
    return record


def _t_bs(record: dict[str, Any], path: Path) -> list[list[float]] | None:
    if "T_BS" not in record:
        return None
    try:
        matrix = np.asarray(record["T_BS"]["data"], dtype=np.float64).reshape(4, 4)
    except (KeyError, TypeError, ValueError) as err:
        raise InputError(f"{path}: T_BS is not a 4 × 4 matrix ({err})") from err
    return matrix.tolist()


def camera_calibration(camera: dict[str, Any], imu: dict[str, Any], source: Path) -> dict[str, Any]:
    """The calibration record of a camera's and an IMU's ``sensor.yaml`` (module docstring).

    Raises:
        InputError: a field that is not what EuRoC writes (the file is named).
    """
    record: dict[str, Any] = {}
    path = source / "sensor.yaml"
    if "intrinsics" in camera:
        try:
            fu, fv, cu, cv = (float(x) for x in camera["intrinsics"])
        except (TypeError, ValueError) as err:
            raise InputError(f"{path}: intrinsics is not [fu, fv, cu, cv] ({err})") from err
        model = str(camera.get("distortion_model", "radial-tangential")).lower()
        if model not in _LENSES:
            raise InputError(
                f"{path}: distortion_model {model!r} has no lbds lens "
                f"({', '.join(_LENSES)}); give a calibration file",
                remedy="calibration",
            )
        coefficients = [float(x) for x in camera.get("distortion_coefficients", [])]
        record |= {
            "camera_matrix": [[fu, 0.0, cu], [0.0, fv, cv], [0.0, 0.0, 1.0]],
            "distortion": coefficients,
            "lens_model": _LENSES[model] if any(coefficients) else "pinhole",
            "line_delay_s": 0.0,
        }
    if "resolution" in camera:
        record["image_size"] = [int(x) for x in camera["resolution"]]
    t_camera, t_imu = _t_bs(camera, path), _t_bs(imu, path)
    if t_camera is not None:
        record["T_BS_camera"] = t_camera
    if t_imu is not None:
        record["T_BS_imu"] = t_imu
    if t_camera is not None:
        r_bs_camera = np.asarray(t_camera)[:3, :3]
        r_bs_imu = np.eye(3) if t_imu is None else np.asarray(t_imu)[:3, :3]
        record["R_camera_imu"] = (r_bs_camera.T @ r_bs_imu).tolist()
    return record


def _rows(csv_path: Path) -> Iterator[tuple[int, list[str]]]:
    """(line number, cells) of every data row."""
    with csv_path.open(newline="") as f:
        reader = csv.reader(f)
        for row in reader:
            if row and not row[0].lstrip().startswith("#"):
                yield reader.line_num, [cell.strip() for cell in row]


def _count(csv_path: Path) -> int:
    return sum(1 for _ in _rows(csv_path))


def row_stamp(cells: list[str], where: str) -> int:
    """A row's first cell as a stamp in integer ns.

    Raises:
        InputError: not an integer, or outside what a recording holds (``where`` named).
    """
    try:
        stamp = int(cells[0])
    except ValueError as err:
        raise InputError(f"{where}: timestamp {cells[0]!r} is not an integer of ns") from err
    check_stamp(stamp, where)
    return stamp


def row_numbers(cells: list[str], count: int, where: str) -> list[float]:
    """The ``count`` numbers after a row's stamp (NaN and infinity kept: the import drops and
    counts such samples).

    Raises:
        InputError: fewer cells, or one that is not a number (``where`` named).
    """
    if len(cells) < count + 1:
        raise InputError(f"{where}: {len(cells)} values, where the row needs {count + 1}")
    try:
        return [float(x) for x in cells[1 : count + 1]]
    except ValueError as err:
        raise InputError(f"{where}: a value is not a number ({err})") from err


class AslSource:
    """An opened ASL folder (module docstring); see
    :class:`lbds.dataset.importers.sources.Source`.

    Raises:
        InputError: no sensor folders, no camera, a sensor.yaml that cannot be read.
        ConfigError: a named folder is missing or of another kind, or several candidates.
    """

    kind = "asl"

    def __init__(self, path: Path, choice: TopicChoice) -> None:
        root = asl_root(path)
        if root is None:
            raise InputError(f"{path}: no sensor folders with a data.csv (ASL / EuRoC layout)")
        self.path, self.root = path, root
        available = {
            d.name: kind
            for d in sorted(root.iterdir())
            if d.is_dir() and (d / "data.csv").is_file() and (kind := stream_kind(d)) is not None
        }
        source = str(path)
        chosen = {
            "image": choose(source, available, IMAGE_ROLE, choice.image),
            "imu": choose(source, available, IMU_ROLE, choice.imu),
            "pose": choose(source, available, POSE_ROLE, choice.pose),
        }
        self.topics = {role: name for role, name in chosen.items() if name is not None}
        camera_yaml = read_sensor_yaml(root / self.topics["image"] / "sensor.yaml")
        imu_yaml = read_sensor_yaml(root / self.topics["imu"] / "sensor.yaml") if (
            "imu" in self.topics) else {}  # fmt: skip
        folder = root / self.topics["image"]
        self.calibration_problem: InputError | None = None
        try:
            self.calibration = camera_calibration(camera_yaml, imu_yaml, folder)
        except InputError as err:  # a lens lbds has none for: a calibration file may replace it
            if err.remedy != "calibration":
                raise
            self.calibration_problem = err
            rest = {k: v for k, v in camera_yaml.items() if k not in _CAMERA_FIELDS}
            self.calibration = camera_calibration(rest, imu_yaml, folder)
        self.frame_rate_hz = float(camera_yaml.get("rate_hz", 0.0) or 0.0)
        self.notes: list[str] = []
        self.body = DEFAULT_BODY
        self.total = sum(_count(root / name / "data.csv") for name in self.topics.values())
        firsts = []
        for name in self.topics.values():
            csv_path = root / name / "data.csv"
            first = next(_rows(csv_path), None)
            if first is not None:
                firsts.append(row_stamp(first[1], f"{csv_path}: line {first[0]}"))
        self.time_origin_ns = min(firsts, default=0)

    def _images(self, name: str) -> Iterator[tuple[int, Event]]:
        folder = self.root / name
        for number, row in _rows(folder / "data.csv"):
            where = f"{folder / 'data.csv'}: line {number}"
            stamp = row_stamp(row, where)
            if len(row) < 2 or not row[1]:
                raise InputError(f"{where}: no file name after the timestamp")
            file = folder / "data" / row[1]
            try:
                data = file.read_bytes()
            except OSError as err:
                raise InputError(f"{file}: cannot read the frame ({err.strerror})") from err
            try:
                pixels = decode_compressed(format_name=file.suffix.lstrip("."), data=data)
            except InputError as err:
                raise InputError(f"{file}: {err}") from err
            yield stamp, Event("image", stamp, stamp, name, pixels)

    def _imu(self, name: str) -> Iterator[tuple[int, Event]]:
        csv_path = self.root / name / "data.csv"
        for number, row in _rows(csv_path):
            where = f"{csv_path}: line {number}"
            stamp = row_stamp(row, where)
            v = row_numbers(row, 6, where)
            sample = ImuSample(stamp, (v[0], v[1], v[2]), (v[3], v[4], v[5]), (0.0, 0.0, 0.0, 0.0))
            yield stamp, Event("imu", stamp, stamp, name, sample)

    def _poses(self, name: str) -> Iterator[tuple[int, Event]]:
        csv_path = self.root / name / "data.csv"
        for number, row in _rows(csv_path):
            where = f"{csv_path}: line {number}"
            stamp = row_stamp(row, where)
            p0, p1, p2, w, x, y, z = row_numbers(row, 7, where)
            norm = math.sqrt(x * x + y * y + z * z + w * w) or 1.0
            sample = PoseSample(
                stamp, (p0, p1, p2), (x / norm, y / norm, z / norm, w / norm), "world", name
            )
            yield stamp, Event("pose", stamp, stamp, name, sample)

    def events(self) -> Iterator[Event]:
        """Every sample of the chosen folders, merged in timestamp order.

        Raises:
            InputError: a frame file is missing or does not decode, or a CSV row is malformed
                (its file and line named).
        """
        readers = {"image": self._images, "imu": self._imu, "pose": self._poses}
        streams = [readers[role](name) for role, name in self.topics.items()]
        for _, event in heapq.merge(*streams, key=lambda item: item[0]):
            yield event

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        """Nothing stays open between events."""
