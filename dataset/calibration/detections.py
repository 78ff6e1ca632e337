"""Views of a calibration target: where its corners were seen in each frame.

A :class:`Detections` comes from a detections CSV (the layout of Kalibr's and yac's AprilGrid
exports, as in ``../shared/fixtures/euroc-imu-april/cam0_aprilgrid.csv.gz``), from a folder of
images or from a recording's camera topic (corners found by :mod:`.targets`).
"""

import csv
import gzip
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lbds.schemas.arrays import FloatArray, IntArray
from lbds.schemas.errors import InputError

#: The detections CSV's columns (``#`` before the first is allowed, as yac writes it).
CSV_COLUMNS = (
    "ts", "tag_rows", "tag_cols", "tag_size", "tag_spacing",
    "kp_x", "kp_y", "p_x", "p_y", "p_z", "tag_id", "corner_idx",
)  # fmt: skip


@dataclass(frozen=True)
class View:
    """One frame's detected target corners.

    Attributes:
        t_ns: the frame's camera timestamp, ns (a CSV's ``ts``; for a recording the image's
            ``publish_time``).
        image_points: (M, 2) pixel (x, y) in the distorted image.
        object_points: (M, 3) the same corners in the target frame, metres.
        ids: (M,) corner ids, unique within the target (AprilGrid: ``4 · tag_id + corner_idx``).
        frame_id: the camera's frame id for a recording's image (its MCAP ``sequence``), else -1.
    """

    t_ns: int
    image_points: FloatArray
    object_points: FloatArray
    ids: IntArray
    frame_id: int = -1


@dataclass(frozen=True)
class Detections:
    """Every view of a target, in time order.

    Attributes:
        views: the views with at least one corner, sorted by ``t_ns``.
        image_size: (width, height) pixels when the source knows it (images), else None.
        source: the file or folder they came from, for messages.
    """

    views: list[View]
    image_size: tuple[int, int] | None
    source: str


def read_detections_csv(path: Path) -> Detections:
    """Read a detections CSV (``.csv`` or ``.csv.gz``; columns :data:`CSV_COLUMNS`).

    Raises:
        InputError: naming the file and the first bad row or missing column.
    """
    try:
        raw = path.read_bytes()
        text = gzip.decompress(raw).decode() if raw[:2] == b"\x1f\x8b" else raw.decode()
    except (OSError, EOFError, gzip.BadGzipFile, UnicodeDecodeError) as err:
        raise InputError(f"{path}: cannot read the detections CSV ({err})") from err
    rows = csv.reader(io.StringIO(text))
    header = [name.strip().lstrip("#").strip() for name in next(rows, [])]
    missing = [name for name in CSV_COLUMNS if name not in header]
    if missing:
        raise InputError(
            f"{path}: not a detections CSV (no column {', '.join(missing)}); expected "
            f"{','.join(CSV_COLUMNS)}"
        )
    index = [header.index(name) for name in CSV_COLUMNS]
    body = [row for row in rows if row]
    try:
        stamps = np.array([int(row[index[0]]) for row in body], dtype=np.int64)
        table = np.array([[float(row[i]) for i in index] for row in body], dtype=np.float64)
    except (ValueError, IndexError) as err:
        raise InputError(f"{path}: a detections row is not numeric ({err})") from err
    if table.size == 0:
        raise InputError(f"{path}: the detections CSV has no rows")
    views = []
    for t in np.unique(stamps):
        rows_t = table[stamps == t]
        ids = (rows_t[:, 10] * 4 + rows_t[:, 11]).astype(np.int64)
        views.append(View(int(t), rows_t[:, 5:7].copy(), rows_t[:, 7:10].copy(), ids))
    return Detections(views, None, str(path))
