"""The calibration record (``lbds.calibration``): what it must hold before anything computes on it.

A recording's calibration comes from a rig file, a calibration tool or a hand edit, so it may be
wrong in every way a text can be: a 2×2 or all-zero camera matrix, NaN in a rotation, an image size
of ``[0, "a"]``. :func:`check_calibration` checks each field that is present (none is required
here; a stage that needs a field says so) and raises one line naming the field and what is wrong,
instead of a ``LinAlgError`` deep inside a stage.
"""

import hashlib
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from lbds.schemas.camera import LENS_MODELS, Camera
from lbds.schemas.errors import InputError, RecordingError

#: A rotation's ``R Rᵀ`` may differ from the identity by this much (rounded YAML values).
ROTATION_TOLERANCE = 1e-3


def _matrix(record: Mapping[str, Any], key: str, shape: tuple[int, ...], source: str) -> Any:
    try:
        value = np.asarray(record[key], dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise RecordingError(f"{source}: calibration {key} is not numeric ({err})") from err
    if value.shape != shape:
        raise RecordingError(
            f"{source}: calibration {key} has shape {value.shape}, expected {shape}; fix the "
            "calibration record, or give a calibration file that replaces it",
            remedy="calibration",
        )
    if not np.all(np.isfinite(value)):
        raise RecordingError(f"{source}: calibration {key} holds NaN or infinity")
    return value


def check_calibration(record: Mapping[str, Any], *, source: str) -> dict[str, Any]:
    """Check a calibration record's fields; return it unchanged (as a dict) when they are sound.

    Checked when present: ``camera_matrix`` (3, 3) finite with positive focal lengths and last row
    ``[0, 0, 1]``; ``distortion`` finite, as many values as ``lens_model`` takes (see
    :mod:`lbds.schemas.camera`); ``line_delay_s`` in [0, 1); ``image_size`` two positive integers;
    every ``R_camera_*`` a finite (3, 3) rotation (orthonormal, determinant +1).

    Args:
        record: the decoded ``lbds.calibration`` record.
        source: the file it came from, for messages.

    Raises:
        RecordingError: naming the field and what is wrong with it.
    """
    if not isinstance(record, Mapping):
        raise RecordingError(f"{source}: the calibration record is not a mapping of fields")
    if "camera_matrix" in record:
        k = _matrix(record, "camera_matrix", (3, 3), source)
        if not (k[0, 0] > 0 and k[1, 1] > 0) or not np.allclose(k[2], [0.0, 0.0, 1.0]):
            raise RecordingError(
                f"{source}: calibration camera_matrix {k.tolist()} is not a camera matrix "
                "(needs fx > 0, fy > 0 and last row [0, 0, 1])"
            )
    if "distortion" in record and record["distortion"] is not None:
        d = np.asarray(record["distortion"], dtype=object).ravel()
        _matrix({"distortion": list(d)}, "distortion", (d.size,), source)
    lens = record.get("lens_model", "radtan")
    if lens not in LENS_MODELS:
        raise RecordingError(
            f"{source}: calibration lens_model {lens!r} is not one of {', '.join(LENS_MODELS)}"
        )
    if "line_delay_s" in record:
        delay = record["line_delay_s"]
        if not isinstance(delay, int | float) or not 0.0 <= float(delay) < 1.0:
            raise RecordingError(
                f"{source}: calibration line_delay_s {delay!r} is not a delay in [0, 1) s per row"
            )
    if "image_size" in record:
        size_value = record["image_size"]
        ok = (
            isinstance(size_value, list | tuple)
            and len(size_value) == 2
            and all(
                isinstance(v, int | float) and float(v).is_integer() and v > 0 for v in size_value
            )
        )
        if not ok:
            raise RecordingError(
                f"{source}: calibration image_size {size_value!r} is not [width, height] in pixels"
            )
    for key in record:
        if key.startswith("R_camera_"):
            r = _matrix(record, key, (3, 3), source)
            if not np.allclose(r @ r.T, np.eye(3), atol=ROTATION_TOLERANCE) or np.linalg.det(r) < 0:
                raise RecordingError(
                    f"{source}: calibration {key} is not a rotation matrix (R Rᵀ ≠ I or det < 0)"
                )
    if "camera_matrix" in record:
        Camera.from_calibration(record, source=source)  # distortion count for the lens model
    return dict(record)


def read_calibration_file(path: Path) -> dict[str, Any]:
    """A calibration file's fields (YAML or JSON, as ``lbds calibrate`` writes them), checked.

    Fields other than the calibration record's (``rms_px``, uncertainties, per-view errors) are
    kept; :func:`with_overrides` lays them over a recording's record.

    Raises:
        InputError: naming the file when it cannot be read or is not a mapping;
        RecordingError: naming the field that is unsound (:func:`check_calibration`).
    """
    try:
        record = yaml.safe_load(path.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as err:
        raise InputError(f"{path}: cannot read the calibration file ({err})") from err
    if not isinstance(record, Mapping):
        raise InputError(f"{path}: a calibration file holds a mapping of fields, not {record!r}")
    return check_calibration(record, source=str(path))


def with_overrides(
    record: Mapping[str, Any], files: Sequence[Path], *, source: str = "calibration"
) -> dict[str, Any]:
    """A recording's calibration record with the fields of each file laid over it, in order.

    What ``lbds sync`` and ``lbds export`` lay over a recording's record: a ``camera.yaml`` from
    ``lbds calibrate camera`` replaces the camera fields, a ``rig-calibration.yaml`` from
    ``lbds calibrate camera-imu`` the ``R_camera_*`` rotations. Camera fields travel together: a
    file with a ``camera_matrix`` but no ``lens_model``/``distortion``/``line_delay_s`` resets
    those to a distortion-free global shutter rather than keeping the recording's.

    Args:
        record: the recorded calibration record.
        files: calibration files, laid over it in order.
        source: where ``record`` came from, for messages.
    """
    merged = dict(record)
    for path in files:
        fields = read_calibration_file(path)
        if "camera_matrix" in fields:
            for key in ("distortion", "lens_model", "line_delay_s"):
                merged.pop(key, None)
        merged |= fields
    return check_calibration(merged, source=", ".join([source, *map(str, files)]))


def calibration_hash(record: Mapping[str, Any]) -> str:
    """The sha256 of a calibration record's content (its canonical JSON: keys sorted)."""
    text = json.dumps(record, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()


@dataclass(frozen=True)
class Calibration:
    """A recording's calibration, resolved once: its record with the override files laid over it
    (:func:`with_overrides`), checked (:func:`check_calibration`).

    Attributes:
        record: the checked fields.
        files: the override files, in the order they were laid over the record.
        source: where the record came from, for messages.
    """

    record: Mapping[str, Any] = field(default_factory=dict)
    files: tuple[Path, ...] = ()
    source: str = "calibration"

    @property
    def content_hash(self) -> str:
        """:func:`calibration_hash` of :attr:`record`: what a sync result made with it carries."""
        return calibration_hash(self.record)

    def as_dict(self) -> dict[str, Any]:
        """A copy of the record."""
        return dict(self.record)


def resolve_calibration(
    recorded: Mapping[str, Any] | None, files: Sequence[Path] = (), *, source: str = "calibration"
) -> Calibration:
    """The calibration every stage uses: ``recorded`` (the recording's ``lbds.calibration``
    record, None: none) with ``files`` laid over it (:func:`with_overrides`), checked.

    Raises:
        InputError: a file cannot be read; RecordingError: a field is unsound.
    """
    paths = tuple(Path(f) for f in files)
    merged = with_overrides(recorded or {}, list(paths), source=source)
    return Calibration(merged, paths, source)
