"""Views of a calibration target: where its corners were seen in each frame.

A :class:`Detections` comes from a detections CSV (the layout of Kalibr's and yac's AprilGrid
exports, as in ``tests/data/fixtures/euroc-imu-april/cam0_aprilgrid.csv.gz``), from a folder
of images or from a recording's camera topic (corners found by :mod:`.targets`).
"""

import csv
import gzip
import io
import logging
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from lbds.schemas.arrays import FloatArray, IntArray
from lbds.schemas.errors import InputError, RecordingError
from lbds.schemas.images import grey, image_array
from lbds.schemas.recording.reader import Recording
from lbds.schemas.topics import CAMERA_IMAGE

if TYPE_CHECKING:
    from lbds.dataset.calibration.targets import TargetSpec

log = logging.getLogger(__name__)

#: ``progress(step, done, total)``, as elsewhere in lbds.
Progress = Callable[[str, int, int], None]
#: Image files :func:`read_image_folder` reads.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm")
#: A view needs this many corners to be kept (four make a homography; fewer tell nothing).
MIN_DETECTED_CORNERS = 4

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
        name: the image's file name for a folder of images, else "".
    """

    t_ns: int
    image_points: FloatArray
    object_points: FloatArray
    ids: IntArray
    frame_id: int = -1
    name: str = ""

    @property
    def label(self) -> str:
        """What messages call this view: its file name, frame id or stamp."""
        if self.name:
            return self.name
        return f"frame {self.frame_id}" if self.frame_id >= 0 else f"t_ns {self.t_ns}"


@dataclass(frozen=True)
class Detections:
    """Every view of a target, in time order.

    Attributes:
        views: the views with at least one corner, sorted by ``t_ns``.
        image_size: (width, height) pixels when the source knows it (images), else None.
        source: the file or folder they came from, for messages.
        notes: what a user should know about the reading (images without the target, corners
            left out for non-finite coordinates), one sentence each.
    """

    views: list[View]
    image_size: tuple[int, int] | None
    source: str
    notes: list[str] = field(default_factory=list)


def finite_views(views: Sequence[View]) -> tuple[list[View], str | None]:
    """The views without their corners of non-finite pixel or target coordinates, and a note
    counting them (None when every corner is finite); a view left with fewer than
    :data:`MIN_DETECTED_CORNERS` corners is dropped and named in the note."""
    kept: list[View] = []
    corners, touched, dropped = 0, 0, []
    for view in views:
        ok = np.all(np.isfinite(view.image_points), axis=1) & np.all(
            np.isfinite(view.object_points), axis=1
        )
        if ok.all():
            kept.append(view)
            continue
        corners += int(np.count_nonzero(~ok))
        touched += 1
        if np.count_nonzero(ok) < MIN_DETECTED_CORNERS:
            dropped.append(view.label)
            continue
        kept.append(
            replace(view, image_points=view.image_points[ok],
                    object_points=view.object_points[ok], ids=view.ids[ok])
        )  # fmt: skip
    if not corners:
        return kept, None
    note = f"{corners} corners with non-finite coordinates left out, in {_count(touched, 'view')}"
    if dropped:
        note += f"; {_count(len(dropped), 'view')} left with fewer than {MIN_DETECTED_CORNERS} "
        note += "corners dropped: " + _listed(dropped)
    return kept, note


def _count(n: int, thing: str) -> str:
    return f"{n} {thing}" if n == 1 else f"{n} {thing}s"


def _listed(names: Sequence[str], most: int = 10) -> str:
    """``a, b, c`` (the first ``most``, then ``… and N more``)."""
    text = ", ".join(names[:most])
    return text + (f" … and {len(names) - most} more" if len(names) > most else "")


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
    lines = text.splitlines()
    header = [name.strip().lstrip("#").strip() for name in next(csv.reader(lines[:1]), [])]
    missing = [name for name in CSV_COLUMNS if name not in header]
    if missing:
        raise InputError(
            f"{path}: not a detections CSV (no column {', '.join(missing)}); expected "
            f"{','.join(CSV_COLUMNS)}"
        )
    index = [header.index(name) for name in CSV_COLUMNS]
    body = "\n".join(line for line in lines[1:] if line.strip())
    if not body:
        raise InputError(f"{path}: the detections CSV has no rows")
    try:  # numpy's C parser: ~20 times faster than csv + float() on 200 000 rows
        stamps = np.loadtxt(
            io.StringIO(body), delimiter=",", usecols=[index[0]], dtype=np.int64, ndmin=1
        )
        table = np.loadtxt(io.StringIO(body), delimiter=",", usecols=index, ndmin=2)
    except (ValueError, IndexError) as err:
        raise InputError(f"{path}: a detections row is not numeric ({err})") from err
    order = np.argsort(stamps, kind="stable")
    stamps, table = stamps[order], table[order]
    unique, starts = np.unique(stamps, return_index=True)
    views = []
    bad = ~np.all(np.isfinite(table[:, 5:12]), axis=1)  # left out below, with a note
    table[bad, 5:7] = np.nan
    table[bad, 10:12] = 0.0
    for t, rows_t in zip(unique, np.split(table, starts[1:]), strict=True):
        ids = (rows_t[:, 10] * 4 + rows_t[:, 11]).astype(np.int64)
        views.append(View(int(t), rows_t[:, 5:7].copy(), rows_t[:, 7:10].copy(), ids))
    views, note = finite_views(views)
    if not views:
        raise InputError(
            f"{path}: none of its {table.shape[0]} corners has finite pixel and target "
            "coordinates; check how the detections were written"
        )
    return Detections(views, None, str(path), [note] if note else [])


def _number_in_name(path: Path) -> int | None:
    """The last run of digits in a file's stem (EuRoC's ``1403636579763555584.png``), or None."""
    runs = re.findall(r"\d+", path.stem)
    return int(runs[-1]) if runs else None


def read_image_folder(
    folder: Path, target: "TargetSpec", *, progress: Progress | None = None
) -> Detections:
    """Detect a target in every image of a folder (:data:`IMAGE_SUFFIXES`, not recursive).

    A view's ``t_ns`` is the last number in its file name when every name has one (EuRoC names
    images by their nanosecond stamp), else the image's index in name order.

    Raises:
        InputError: the folder has no images, an image cannot be read, or sizes differ.
    """
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise InputError(
            f"{folder}: no images ({', '.join(IMAGE_SUFFIXES)}); give a folder of target images"
        )
    numbers = [_number_in_name(p) for p in files]
    if all(n is not None for n in numbers) and len(set(numbers)) == len(numbers):
        files = [p for _, p in sorted(zip(numbers, files, strict=True))]
        stamps = sorted(int(n) for n in numbers if n is not None)
    else:
        stamps = list(range(len(files)))
    views, size, missed = [], None, []
    for index, (path, t_ns) in enumerate(zip(files, stamps, strict=True)):
        image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if image is None:
            raise InputError(f"{path}: cannot read this image; remove it or convert it to PNG")
        this_size = (int(image.shape[1]), int(image.shape[0]))
        if size is not None and this_size != size:
            raise InputError(
                f"{path}: {this_size[0]}x{this_size[1]} pixels, the images before it "
                f"{size[0]}x{size[1]}; give one camera's images"
            )
        size = this_size
        view = _detect_view(target, image, t_ns, -1, path.name)
        if view is not None:
            views.append(view)
        else:
            missed.append(path.name)
        if progress is not None:
            progress("detecting corners", index + 1, len(files))
    log.info("%s: target seen in %d of %d images", folder, len(views), len(files))
    if not views:
        raise _not_found(target, folder, len(files), "images")
    notes = []
    if missed:
        notes.append(
            f"target not found in {len(missed)} of {len(files)} images, left out: "
            + _listed(missed)
        )
    return Detections(views, size, str(folder), notes)


def _not_found(target: "TargetSpec", source: Path, read: int, what: str) -> InputError:
    return InputError(
        f"{source}: {target.spec} found in none of the {read} {what} read; {target.counts()}; "
        "check the target spec",
        remedy="target",
    )


def read_recording_views(
    path: Path, target: "TargetSpec", *, progress: Progress | None = None, cache: bool = True
) -> Detections:
    """Detect a target in every camera image of an lbds recording.

    A view's ``t_ns`` is the image message's ``publish_time`` (the camera's own clock) and its
    ``frame_id`` the message's MCAP ``sequence`` (the camera's frame id). With ``cache`` the
    detections are read from, or stored in, :mod:`.detections_cache`.

    Raises:
        RecordingError: the recording cannot be read or has no camera images.
    """
    from lbds.dataset.calibration import detections_cache

    if cache:
        cached = detections_cache.load(path, target.spec)
        if cached is not None:
            return cached
    found = _detect_recording(path, target, progress)
    if cache:
        detections_cache.store(path, target.spec, found)
    return found


def _detect_recording(path: Path, target: "TargetSpec", progress: Progress | None) -> Detections:
    with Recording(path) as recording:
        summary = recording.topics.get(CAMERA_IMAGE.name)
        if summary is None or summary.message_count == 0:
            raise RecordingError(f"{path}: no camera images ({CAMERA_IMAGE.name}) to calibrate")
        total = summary.message_count
        views, size, missed, read = [], None, [], 0
        for index, item in enumerate(recording.messages([CAMERA_IMAGE])):
            read += 1
            image = grey(image_array(item.message))
            size = (int(image.shape[1]), int(image.shape[0]))
            view = _detect_view(target, image, int(item.publish_time_ns), int(item.sequence))
            if view is not None:
                views.append(view)
            else:
                missed.append(f"frame {item.sequence}")
            if progress is not None:
                progress("detecting corners", index + 1, total)
    log.info("%s: target seen in %d of %d images", path, len(views), total)
    if not views:
        raise _not_found(target, path, read, f"{CAMERA_IMAGE.name} images")
    views.sort(key=lambda v: v.t_ns)
    notes = []
    if missed:
        notes.append(
            f"target not found in {len(missed)} of {read} images, left out: " + _listed(missed)
        )
    return Detections(views, size, str(path), notes)


def _detect_view(
    target: "TargetSpec", image: np.ndarray, t_ns: int, frame_id: int, name: str = ""
) -> View | None:
    points, ids = target.detect(image)
    if ids.size < MIN_DETECTED_CORNERS:
        return None
    return View(t_ns, points, target.points_of(ids), ids, frame_id, name)
