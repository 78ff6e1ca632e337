"""Read a benchmark split (HDF5), lazily, frame by frame.

The layout is the contract of ``schemas/split_layout.json`` (see the README, "Splits"). Nothing is
read until it is asked for: a :class:`Split` or :class:`Sequence` holds the file's path and opens
the file on first access, once per process. Both pickle as their path and name, so they drop into
a PyTorch or JAX data loader with worker processes (each worker reopens the file)::

    from lbds.dataset.split import open_split

    with open_split("Sp05.h5") as split:
        seq = split.sequences["Sp05-000"]
        frame = seq[3]
        frame.blurred, frame.psf, frame.corners, frame.motion["fog"]["t"]
"""

import contextlib
import json
import logging
import os
import threading
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any, overload

import h5py
import numpy as np
from numpy.typing import NDArray

from lbds.schemas import SCHEMA_DIR
from lbds.schemas.camera import Camera
from lbds.schemas.errors import RecordingError, SplitError

log = logging.getLogger(__name__)

FORMAT = "lbds-split"
LAYOUT_PATH = SCHEMA_DIR / "split_layout.json"


@cache
def split_layout() -> dict[str, Any]:
    """The machine-readable layout ``schemas/split_layout.json``, parsed."""
    layout: dict[str, Any] = json.loads(LAYOUT_PATH.read_text())
    return layout


def format_version() -> int:
    """The split format version this lbds writes and reads."""
    return int(split_layout()["format_version"])


def attr_value(value: Any) -> Any:
    """An HDF5 attribute as a plain Python value (str, int, float, bool or an array)."""
    if isinstance(value, bytes):
        return value.decode("utf-8")
    if isinstance(value, np.generic):
        return value.item()
    return value


def calibration_record(group: h5py.Group, names: Iterable[str] | None = None) -> dict[str, Any]:
    """A split's ``/calibration`` group as a calibration record (:class:`Camera` reads it).

    Matrices are arrays; ``distortion`` is a list of floats (0, 4, 5 or 8), ``lens_model`` a
    str and ``line_delay_s`` a float. A file written before those two existed gets their
    defaults, ``"radtan"`` and 0 (a global shutter).

    Args:
        group: the ``/calibration`` group.
        names: the datasets to read (default: all).
    """
    record: dict[str, Any] = {}
    for name in group if names is None else names:
        value = group[name][()]
        if name == "lens_model":
            record[name] = value.decode("utf-8") if isinstance(value, bytes) else str(value)
        elif name == "line_delay_s":
            record[name] = float(value)
        elif name == "distortion":
            record[name] = [float(v) for v in np.asarray(value, dtype=np.float64).ravel()]
        else:
            record[name] = np.asarray(value)
    if names is None:
        record.setdefault("lens_model", "radtan")
        record.setdefault("line_delay_s", 0.0)
    return record


@dataclass
class Frame:
    """One frame of a sequence, with its ground truth.

    Attributes:
        sequence: the sequence's name.
        index: the frame's index in the sequence.
        blurred: (H, W) or (H, W, 3) uint8 image.
        sharp: the sharp reference, same shape, or None where none exists.
        psf: (Gy, Gx, kh, kw) float32 kernels, each ≥ 0 and summing to 1.
        psf_centers: (Gy, Gx, 2) pixel (x, y) centre of each kernel's image region.
        corners: (Mi, 2) ground-truth corners of this frame, pixel (x, y).
        t_exposure: (2,) exposure start and end on the rig timeline, seconds.
        blur_px: largest blur extent from the PSF, pixels.
        blur_estimate_px: blur extent estimated from the image (thesis §3.3), pixels.
        motion: per stream, each field's samples with start ≤ t ≤ end of the exposure window.
        trigger_index: rail sets: the trigger position k (the same view in every speed's split);
            -1 where the camera ran free.
    """

    sequence: str
    index: int
    blurred: NDArray[np.uint8]
    sharp: NDArray[np.uint8] | None
    psf: NDArray[np.float32]
    psf_centers: NDArray[np.floating[Any]]
    corners: NDArray[np.floating[Any]]
    t_exposure: NDArray[np.float64]
    blur_px: float
    blur_estimate_px: float
    motion: dict[str, dict[str, NDArray[Any]]] = field(default_factory=dict)
    trigger_index: int = -1


class _Handle:
    """A path and the h5py file opened from it: once per process, on first use.

    Pickles as the path alone; a forked worker notices the changed process id and reopens.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self._file: h5py.File | None = None
        self._pid = 0
        self._lock = threading.Lock()

    def __getstate__(self) -> dict[str, Any]:
        return {"path": self.path}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__(state["path"])  # type: ignore[misc]

    @property
    def file(self) -> h5py.File:
        with self._lock:
            if self._file is None or self._pid != os.getpid():
                self._file = _open_h5(self.path)
                self._pid = os.getpid()
            return self._file

    def close(self) -> None:
        with self._lock:
            if self._file is not None and self._pid == os.getpid():
                self._file.close()
            self._file = None


def _open_h5(path: Path) -> h5py.File:
    if not path.is_file():
        raise SplitError(f"{path}: no such file; give the path of a split (.h5) file")
    try:
        h5 = h5py.File(path, "r")
    except OSError as err:
        raise SplitError(
            f"{path}: not a readable HDF5 file (truncated or not a split?); rebuild it with "
            f"SplitWriter or check it with lbds.dataset.validate.validate_split"
        ) from err
    found = attr_value(h5.attrs.get("format"))
    if found != FORMAT:
        h5.close()
        raise SplitError(f"{path}: root attribute format is {found!r}, not {FORMAT!r}: not a split")
    version = attr_value(h5.attrs.get("format_version"))
    if version != format_version():
        h5.close()
        raise SplitError(
            f"{path}: split format_version {version!r}, this lbds reads {format_version()}; "
            f"use a matching lbds or rebuild the split"
        )
    return h5


class Sequence:
    """One sequence of a split: ``len(seq)`` frames, ``seq[i]`` a :class:`Frame`, lazily read."""

    def __init__(self, handle: _Handle, name: str) -> None:
        self._handle = handle
        self.name = name
        self._cache: dict[str, Any] = {}

    def __getstate__(self) -> dict[str, Any]:
        return {"handle": self._handle, "name": self.name}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__(state["handle"], state["name"])  # type: ignore[misc]

    def __repr__(self) -> str:
        return f"Sequence({self.name!r}, path={str(self._handle.path)!r})"

    @property
    def group(self) -> h5py.Group:
        """The sequence's h5py group (``/sequences/<name>``)."""
        try:
            group: h5py.Group = self._handle.file["sequences"][self.name]
        except KeyError as err:
            raise SplitError(
                f"{self._handle.path}: no group /sequences/{self.name}; "
                f"list the sequences with open_split(path).sequences"
            ) from err
        return group

    def dataset(self, name: str) -> h5py.Dataset:
        """A dataset of the sequence by relative path, e.g. ``"frames/blurred"``.

        Raises:
            SplitError: the sequence has no such dataset.
        """
        try:
            ds = self.group[name]
        except KeyError as err:
            raise SplitError(
                f"{self._handle.path}: no dataset /sequences/{self.name}/{name}; "
                f"check the file with lbds.dataset.validate.validate_split"
            ) from err
        if not isinstance(ds, h5py.Dataset):
            raise SplitError(f"{self._handle.path}: /sequences/{self.name}/{name} is not a dataset")
        return ds

    def _cached(self, key: str, name: str) -> NDArray[Any]:
        if key not in self._cache:
            self._cache[key] = self.dataset(name)[()]
        value: NDArray[Any] = self._cache[key]
        return value

    @property
    def attrs(self) -> dict[str, Any]:
        """The sequence's attributes: scene, speed (m/s), exposure (s), frame_rate (Hz), …"""
        if "attrs" not in self._cache:
            self._cache["attrs"] = {k: attr_value(v) for k, v in self.group.attrs.items()}
        attrs: dict[str, Any] = self._cache["attrs"]
        return attrs

    @property
    def sync(self) -> dict[str, Any]:
        """The ``sync`` group's attributes (clock maps and their quality); JSON text decoded."""
        out: dict[str, Any] = {}
        for key, raw in self.group["sync"].attrs.items():
            value = attr_value(raw)
            if isinstance(value, str) and value[:1] in "[{":
                with contextlib.suppress(ValueError):
                    value = json.loads(value)
            out[key] = value
        return out

    @property
    def has_sharp(self) -> bool:
        """Whether the sequence has sharp reference frames."""
        return "sharp" in self.group["frames"]

    @property
    def streams(self) -> list[str]:
        """The motion streams of the sequence (fog, imu, mocap, …)."""
        return list(self.group["motion"].keys())

    @property
    def t_exposure(self) -> NDArray[np.float64]:
        """(N, 2) exposure windows of every frame, seconds on the rig timeline."""
        return self._cached("t_exposure", "frames/t_exposure")

    @property
    def blur_px(self) -> NDArray[np.float64]:
        """(N,) every frame's largest blur extent from the PSF, pixels (``frames/blur_px``)."""
        return np.asarray(self._cached("blur_px", "frames/blur_px"), dtype=np.float64)

    @property
    def trigger_indices(self) -> NDArray[np.int64]:
        """(N,) every frame's trigger position (rail sets); all -1 where the camera ran free."""
        if "trigger_index" not in self.group["frames"]:
            return np.full(len(self), -1, dtype=np.int64)
        return np.asarray(self._cached("trigger_index", "frames/trigger_index"), dtype=np.int64)

    def motion_shapes(self, stream: str) -> dict[str, tuple[int, ...]]:
        """The shape of every field of one motion stream (``t`` included), without reading it.

        Raises:
            SplitError: the sequence has no such stream.
        """
        return {name: tuple(ds.shape) for name, ds in self._motion_group(stream).items()}

    def motion_stream(
        self, stream: str, fields: Iterable[str] | None = None
    ) -> dict[str, NDArray[Any]]:
        """Every sample of one motion stream over the whole sequence (read once, then kept).

        Args:
            stream: a name of :attr:`streams` (fog, imu, mocap, rail, …).
            fields: the fields to read; None for all. ``t`` is always included.

        Returns:
            per field, its (T, ...) samples, ``t`` (T,) seconds on the rig timeline.

        Raises:
            SplitError: the sequence has no such stream or field.
        """
        names = list(self._motion_group(stream)) if fields is None else ["t", *fields]
        return {
            name: self._cached(f"motion/{stream}/{name}", f"motion/{stream}/{name}")
            for name in dict.fromkeys(names)
        }

    def _motion_group(self, stream: str) -> h5py.Group:
        motion = self.group["motion"]
        if stream not in motion:
            raise SplitError(
                f"{self._handle.path}: sequence {self.name} has no motion stream {stream!r} "
                f"(it has {', '.join(motion) or 'none'})"
            )
        group: h5py.Group = motion[stream]
        return group

    def __len__(self) -> int:
        return int(self.dataset("frames/t_exposure").shape[0])

    @overload
    def __getitem__(self, index: int) -> Frame: ...

    @overload
    def __getitem__(self, index: slice) -> list[Frame]: ...

    def __getitem__(self, index: int | slice) -> Frame | list[Frame]:
        if isinstance(index, slice):
            return [self._frame(i) for i in range(*index.indices(len(self)))]
        n = len(self)
        i = int(index)
        if i < 0:
            i += n
        if not 0 <= i < n:
            raise IndexError(f"frame {index} out of range for sequence {self.name} of {n} frames")
        return self._frame(i)

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self._frame(i)

    def motion_window(self, start: float, end: float) -> dict[str, dict[str, NDArray[Any]]]:
        """Every motion stream's samples with ``start <= t <= end`` (rig timeline, seconds).

        Returns:
            per stream, per field (``t`` included), the (K, ...) samples inside the window.
        """
        out: dict[str, dict[str, NDArray[Any]]] = {}
        motion = self.group["motion"]
        for stream in motion:
            t = self._cached(f"motion/{stream}/t", f"motion/{stream}/t")
            lo = int(np.searchsorted(t, start, side="left"))
            hi = int(np.searchsorted(t, end, side="right"))
            fields: dict[str, NDArray[Any]] = {"t": t[lo:hi]}
            for name, ds in motion[stream].items():
                if name != "t":
                    fields[name] = ds[lo:hi]
            out[stream] = fields
        return out

    def _frame(self, i: int) -> Frame:
        frames = self.group["frames"]
        offsets = self._cached("offsets", "corners/offsets")
        t_exposure = self.t_exposure[i]
        return Frame(
            sequence=self.name,
            index=i,
            blurred=frames["blurred"][i],
            sharp=frames["sharp"][i] if "sharp" in frames else None,
            psf=self.dataset("psf/kernels")[i],
            psf_centers=self._cached("centers", "psf/centers"),
            corners=self.dataset("corners/points")[int(offsets[i]) : int(offsets[i + 1])],
            t_exposure=t_exposure,
            blur_px=float(self._cached("blur_px", "frames/blur_px")[i]),
            blur_estimate_px=float(self._cached("blur_estimate_px", "frames/blur_estimate_px")[i]),
            motion=self.motion_window(float(t_exposure[0]), float(t_exposure[1])),
            trigger_index=(
                int(self._cached("trigger_index", "frames/trigger_index")[i])
                if "trigger_index" in frames
                else -1
            ),
        )


class Split:
    """A benchmark split file: root attributes, calibration, and its sequences in stored order.

    Use :func:`open_split`. ``len(split)`` is the number of sequences. Closing is optional (the
    file closes with the process) but a ``with`` block closes it at its end.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self._handle = _Handle(Path(path))
        self._calibration: dict[str, Any] | None = None
        self._sequences: dict[str, Sequence] | None = None

    def __getstate__(self) -> dict[str, Any]:
        return {"handle": self._handle}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__(state["handle"].path)  # type: ignore[misc]

    def __repr__(self) -> str:
        return f"Split({str(self.path)!r})"

    @property
    def path(self) -> Path:
        """The split file's path."""
        return self._handle.path

    @property
    def file(self) -> h5py.File:
        """The open h5py file (opened on first access)."""
        return self._handle.file

    @property
    def attrs(self) -> dict[str, Any]:
        """Root attributes: format, format_version, split, source, lbds_version, created, …"""
        return {k: attr_value(v) for k, v in self.file.attrs.items()}

    @property
    def calibration(self) -> dict[str, Any]:
        """The ``/calibration`` record (:func:`calibration_record`): camera_matrix (3, 3),
        distortion (list of 0, 4, 5 or 8 floats), lens_model (str), line_delay_s (float),
        image_size (2,) = (W, H), R_camera_* (3, 3); ``Camera.from_calibration`` reads it."""
        if self._calibration is None:
            try:
                group = self.file["calibration"]
            except KeyError as err:
                raise SplitError(
                    f"{self.path}: no /calibration group; check the file with validate_split()"
                ) from err
            self._calibration = calibration_record(group)
        return self._calibration

    @property
    def camera(self) -> Camera:
        """The split's camera (:class:`lbds.schemas.camera.Camera`: lens and shutter).

        Raises:
            SplitError: ``/calibration`` does not make a camera.
        """
        try:
            return Camera.from_calibration(self.calibration, source=str(self.path))
        except RecordingError as err:
            raise SplitError(f"{err}; check the file with validate_split()") from err

    @property
    def sequences(self) -> Mapping[str, Sequence]:
        """The sequences by name, in the order they were written."""
        if self._sequences is None:
            try:
                names = list(self.file["sequences"].keys())
            except KeyError as err:
                raise SplitError(
                    f"{self.path}: no /sequences group; check the file with validate_split()"
                ) from err
            self._sequences = {name: Sequence(self._handle, name) for name in names}
        return self._sequences

    def __len__(self) -> int:
        return len(self.sequences)

    def __iter__(self) -> Iterator[Sequence]:
        return iter(self.sequences.values())

    def close(self) -> None:
        """Close the file (it reopens on the next access)."""
        self._handle.close()

    def __enter__(self) -> "Split":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_split(path: str | os.PathLike[str]) -> Split:
    """Open a split file and check that it is one.

    Args:
        path: the ``.h5`` file.

    Raises:
        SplitError: missing, not HDF5, not an lbds split, or an unsupported format version.
    """
    split = Split(path)
    split.file  # noqa: B018  (open now, so that a bad path fails here)
    log.debug("opened split %s: %d sequences", split.path, len(split))
    return split
