"""Gyroflow's ``.gcsv`` gyro logs: header lines and data rows → IMU samples (pure, no I/O).

The format (Gyroflow's documentation, "GCSV format", versions 1.0–1.3; read the same way by
Gyroflow's telemetry-parser):

.. code-block:: text

    GYROFLOW IMU LOG            (or CAMERA IMU LOG)
    version,1.3
    id,custom_logger_name
    orientation,YxZ
    …                           optional fields: note, fwversion, timestamp, vendor,
                                videofilename, lensprofile, lens_info, frame_readout_time [ms],
                                frame_readout_direction
    tscale,0.001                t × tscale = seconds
    gscale,0.00122173047        gx × gscale = rad/s
    ascale,0.00048828125        ax × ascale = g (with accelerometer columns)
    t,gx,gy,gz,ax,ay,az         or t,gx,gy,gz (gyro only), or …,mx,my,mz (magnetometer, unused)
    0,39,86,183,-1137,-15689,-2986
    …

``orientation`` maps the logged axes to Gyroflow's expected ones: its i-th letter names the raw
axis that becomes expected axis i, a lower-case letter that axis negated (``YxZ``: expected
(x, y, z) = (raw y, −raw x, raw z)). :func:`gcsv_sample` applies the scales and this mapping, and
gives the acceleration in m/s² (× 9.80665). Which way Gyroflow's expected axes point in the
camera is not lbds's to assume: the recording's ``R_camera_imu`` (a calibration file) ties them to
the camera's.
"""

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from lbds.dataset.importers.checks import MAX_STAMP_NS
from lbds.dataset.importers.codecs import ImuSample
from lbds.schemas.errors import InputError

#: The first line of a Gyroflow gyro log (either).
MAGIC = ("GYROFLOW IMU LOG", "CAMERA IMU LOG")
#: Standard gravity, m/s² per g.
G = 9.80665
_GYRO, _ACCEL, _MAGNETOMETER = ("gx", "gy", "gz"), ("ax", "ay", "az"), ("mx", "my", "mz")
#: The column lines the format allows.
COLUMNS = (("t", *_GYRO), ("t", *_GYRO, *_ACCEL), ("t", *_GYRO, *_ACCEL, *_MAGNETOMETER))
#: Header lines read before giving up on finding the column line.
MAX_HEADER_LINES = 200


@dataclass(frozen=True)
class GcsvHeader:
    """What a ``.gcsv``'s header says (module docstring).

    Attributes:
        fields: every ``key,value`` line as written (keys in lower case).
        orientation: the orientation string (``XYZ``: the axes as logged).
        axes: (3, 3) the signed permutation of ``orientation``: expected = axes @ raw.
        tscale: seconds per unit of ``t``.
        gscale: rad/s per unit of ``gx``, ``gy``, ``gz``.
        ascale: g per unit of ``ax``, ``ay``, ``az`` (None without accelerometer columns).
        columns: the column names.
        lines: header lines, the column line included (data starts after them).
    """

    fields: dict[str, str]
    orientation: str
    axes: NDArray[np.float64] = field(repr=False)
    tscale: float
    gscale: float
    ascale: float | None
    columns: tuple[str, ...]
    lines: int

    @property
    def unix_start_ns(self) -> int | None:
        """The ``timestamp`` field (UNIX seconds when logging began) in ns, None without one."""
        value = self.fields.get("timestamp")
        return None if value is None else round(float(value) * 1e9)

    @property
    def readout_s(self) -> float | None:
        """``frame_readout_time`` (written in ms) in seconds, None without one."""
        value = self.fields.get("frame_readout_time")
        return None if value is None else float(value) / 1000.0

    @property
    def readout_direction(self) -> str:
        """``frame_readout_direction``: 0 top to bottom (also when absent), 1 bottom to top,
        2 left to right, 3 right to left (telemetry-parser also reads 180, 270, 90)."""
        return self.fields.get("frame_readout_direction", "0")


def orientation_axes(orientation: str) -> NDArray[np.float64]:
    """(3, 3) signed permutation of an orientation string such as ``YxZ`` (module docstring).

    Raises:
        InputError: not three letters naming each of x, y, z once.
    """
    letters = orientation.strip()
    if len(letters) != 3 or sorted(letters.upper()) != ["X", "Y", "Z"]:
        raise InputError(
            f"orientation {orientation!r} is not three of X, Y, Z (each once; lower case: "
            "negated), e.g. YxZ"
        )
    axes = np.zeros((3, 3))
    for row, letter in enumerate(letters):
        axes[row, "XYZ".index(letter.upper())] = 1.0 if letter.isupper() else -1.0
    return axes


def _scale(fields: dict[str, str], name: str) -> float:
    if name not in fields:
        raise InputError(f"its header has no {name} line (a Gyroflow log states {name},VALUE)")
    try:
        value = float(fields[name])
    except ValueError as err:
        raise InputError(f"{name} {fields[name]!r} is not a number") from err
    if not np.isfinite(value) or value <= 0.0:
        raise InputError(f"{name} {fields[name]!r} is not a positive number")
    return value


def parse_header(lines: Sequence[str]) -> GcsvHeader:
    """The header of a ``.gcsv`` from its first lines (the column line among them).

    Args:
        lines: the file's first lines (up to :data:`MAX_HEADER_LINES`), without line ends.

    Raises:
        InputError: a first line that is not :data:`MAGIC` (not a Gyroflow log), no column line,
            columns other than :data:`COLUMNS`, a missing or bad ``orientation``, ``tscale``,
            ``gscale`` (``ascale`` with accelerometer columns), or a bad optional number.
    """
    first = lines[0].lstrip("\ufeff").strip() if lines else ""
    if first not in MAGIC:
        raise InputError(
            f"not a Gyroflow gyro log: its first line is {first[:40]!r}, not "
            f"{' or '.join(repr(m) for m in MAGIC)}"
        )
    fields: dict[str, str] = {}
    columns: tuple[str, ...] = ()
    number = 1
    while not columns:
        number += 1
        if number > len(lines):
            raise InputError(f"no column line (t,gx,gy,gz[,…]) in its first {len(lines)} lines")
        line = lines[number - 1]
        cells = [cell.strip().lower() for cell in line.split(",")]
        if cells[0] in ("t", "time"):
            columns = ("t", *cells[1:])
        elif len(cells) >= 2 and cells[0]:
            fields[cells[0]] = line.split(",", 1)[1].strip()
    if columns not in COLUMNS:
        raise InputError(
            f"columns {','.join(columns)} are not t,gx,gy,gz, t,gx,gy,gz,ax,ay,az or "
            "t,gx,gy,gz,ax,ay,az,mx,my,mz"
        )
    if "orientation" not in fields:
        raise InputError("its header has no orientation line (e.g. orientation,XYZ)")
    axes = orientation_axes(fields["orientation"])
    has_accel = len(columns) >= 7
    header = GcsvHeader(
        fields=fields, orientation=fields["orientation"], axes=axes,
        tscale=_scale(fields, "tscale"), gscale=_scale(fields, "gscale"),
        ascale=_scale(fields, "ascale") if has_accel else None, columns=columns, lines=number,
    )  # fmt: skip
    _optional(fields, "timestamp", MAX_STAMP_NS / 1e9, "UNIX seconds from 1970 to 2038")
    _optional(fields, "frame_readout_time", 1000.0, "ms from 0 to 1000")
    return header


def _optional(fields: dict[str, str], name: str, most: float, meaning: str) -> None:
    if name not in fields:
        return
    try:
        value = float(fields[name])
    except ValueError as err:
        raise InputError(f"{name} {fields[name]!r} is not a number") from err
    if not 0.0 <= value <= most:  # NaN too
        raise InputError(f"{name} {fields[name]!r} is not a time in {meaning}")


def gcsv_sample(cells: Sequence[str], header: GcsvHeader) -> ImuSample:
    """One data row as an IMU sample: stamp ``t × tscale`` in integer ns, rates in rad/s and
    acceleration in m/s², both in the expected axes (module docstring).

    A NaN or infinite rate or acceleration is kept (the import drops and counts such samples).

    Raises:
        InputError: a row of another length than the columns, a cell that is not a number, or a
            ``t`` that is no time a recording holds (NaN, infinite, beyond ±68 years).
    """
    if len(cells) != len(header.columns):
        raise InputError(f"{len(cells)} values where the columns are {','.join(header.columns)}")
    try:
        values = [float(cell) for cell in cells]
    except ValueError as err:
        raise InputError(f"a value is not a number ({err})") from err
    seconds = values[0] * header.tscale
    if not abs(seconds) <= MAX_STAMP_NS / 1e9:  # NaN too
        raise InputError(
            f"t {cells[0]} is no time a recording holds (t × tscale = {seconds:g} s; finite, "
            f"within ±{MAX_STAMP_NS / 1e9:.0f} s)"
        )
    stamp = round(seconds * 1e9)
    w = header.axes @ (np.asarray(values[1:4]) * header.gscale)
    if header.ascale is None:
        a = np.zeros(3)
    else:
        a = header.axes @ (np.asarray(values[4:7]) * (header.ascale * G))
    return ImuSample(
        stamp_ns=stamp,
        angular_velocity=(float(w[0]), float(w[1]), float(w[2])),
        linear_acceleration=(float(a[0]), float(a[1]), float(a[2])),
        orientation_xyzw=(0.0, 0.0, 0.0, 0.0),
        has_acceleration=header.ascale is not None,
    )
