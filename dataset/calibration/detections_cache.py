"""A cache of a recording's target detections, so ``calibrate camera`` and each ``camera-imu``
run detect the corners of a recording once (about 60 s for 900 frames of 1280 × 960).

An entry is one ``.npz`` in ``$LBDS_CACHE_DIR`` (default ``$XDG_CACHE_HOME/lbds`` or
``~/.cache/lbds``), under ``detections/``, keyed by the recording's resolved path, size and
modification time, the target spec and :data:`DETECTOR_VERSION` (bumped when the detection
changes), so an edited or replaced recording is detected again. Nothing is written beside the
recording. An unreadable entry is detected again; a cache that cannot be written costs a warning,
never the calibration.
"""

import hashlib
import json
import logging
import os
from pathlib import Path

import numpy as np

from lbds.dataset.calibration.detections import Detections, View
from lbds.schemas.outputs import atomic_output

log = logging.getLogger(__name__)

#: Part of every key: bump it when the corner detection changes.
DETECTOR_VERSION = 2  # 2: the classic chessboard detector where the SB one fails
#: The environment variable that moves the cache.
CACHE_VARIABLE = "LBDS_CACHE_DIR"


def cache_folder() -> Path:
    """Where detections are cached (module docstring)."""
    root = os.environ.get(CACHE_VARIABLE) or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "lbds"
    )
    return Path(root) / "detections"


def entry_path(recording: Path, target_spec: str) -> Path:
    """The cache entry of ``recording``'s detections of ``target_spec``."""
    stat = recording.stat()
    key = json.dumps(
        [str(recording.resolve()), stat.st_size, stat.st_mtime_ns, target_spec, DETECTOR_VERSION]
    )
    return cache_folder() / f"{hashlib.sha256(key.encode()).hexdigest()[:32]}.npz"


def load(recording: Path, target_spec: str) -> Detections | None:
    """The cached detections, or None (none cached, or an unreadable entry)."""
    path = entry_path(recording, target_spec)
    if not path.is_file():
        return None
    try:
        with np.load(path) as data:
            bounds = np.concatenate([[0], np.cumsum(data["counts"])])
            views = [
                View(int(t), data["points"][a:b], data["objects"][a:b], data["ids"][a:b], int(f))
                for t, f, a, b in zip(
                    data["t_ns"], data["frame_id"], bounds[:-1], bounds[1:], strict=True
                )
            ]
            size = tuple(int(v) for v in data["image_size"])
            notes = [str(note) for note in data["notes"]]
    except (OSError, KeyError, ValueError) as err:
        log.warning("%s: unreadable detections cache entry (%s); detecting again", path, err)
        return None
    log.info("%s: %d views of %s from the cache %s", recording, len(views), target_spec, path)
    return Detections(views, (size[0], size[1]) if len(size) == 2 else None, str(recording), notes)


def store(recording: Path, target_spec: str, found: Detections) -> None:
    """Cache ``found`` (a warning, no error, when the cache cannot be written)."""
    path = entry_path(recording, target_spec)
    views = found.views
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_output(path, label="cache") as temporary, temporary.open("wb") as sink:
            np.savez(
                sink,
                t_ns=np.array([v.t_ns for v in views], dtype=np.int64),
                frame_id=np.array([v.frame_id for v in views], dtype=np.int64),
                counts=np.array([len(v.ids) for v in views], dtype=np.int64),
                points=np.concatenate([v.image_points for v in views] or [np.zeros((0, 2))]),
                objects=np.concatenate([v.object_points for v in views] or [np.zeros((0, 3))]),
                ids=np.concatenate([v.ids for v in views] or [np.zeros(0, np.int64)]),
                image_size=np.array(found.image_size or (), dtype=np.int64),
                notes=np.array(found.notes, dtype=np.str_),
            )
    except Exception as err:  # any failure to cache: the calibration goes on without it
        log.warning("detections not cached at %s: %s", path, err)
