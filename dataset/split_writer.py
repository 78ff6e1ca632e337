"""Write a benchmark split (HDF5) following ``schemas/split_layout.json``.

Frames and kernels are written one frame at a time (one HDF5 chunk per frame, gzip level 4 with
shuffle), so a sequence of 1280×960 frames never has to be in memory whole: pass iterators. The
file is written to a hidden temporary file beside ``path``
(:func:`lbds.schemas.outputs.temporary_path`) and renamed when the writer closes without error,
so a crash never leaves a file that looks complete and an existing ``path`` stays as it was until
then. A write that fails (a full disk: h5py raises ``OSError``, or ``RuntimeError`` when closing)
removes the temporary file and raises :class:`~lbds.schemas.errors.OutputError` ("no space left
on …")::

    with SplitWriter("Sp05.h5", split="Sp05", source="simulated", description="…") as w:
        w.write_calibration(camera_matrix=K, distortion=d, image_size=(1280, 960), ...)
        w.add_sequence("Sp05-000", attrs={...}, blurred=frames, t_exposure=t, ...)
"""

import collections
import concurrent.futures
import contextlib
import itertools
import json
import logging
import os
import re
import zlib
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from types import TracebackType
from typing import Any

import h5py
import numpy as np
from numpy.typing import ArrayLike, NDArray

from lbds.dataset.split import FORMAT, format_version, split_layout
from lbds.schemas import lbds_version, software_versions
from lbds.schemas.camera import Camera
from lbds.schemas.errors import RecordingError, SplitError
from lbds.schemas.outputs import os_error, temporary_path

log = logging.getLogger(__name__)

GZIP_LEVEL = 4
#: Frames and kernels: deflate level 1, as fast as 4 compresses a camera's noisy frames.
FRAME_GZIP_LEVEL = 1
_SMALL = 4096  # arrays with fewer elements are stored contiguous, without filters
SEQUENCE_ATTRS: dict[str, type] = {
    "scene": str,
    "speed": float,
    "exposure": float,
    "frame_rate": float,
    "source_recording": str,
    "source_checksum": str,
}
#: ``/calibration``'s numeric datasets: allowed shapes and dtype (``lens_model`` is a string).
CALIBRATION_SHAPES: dict[str, tuple[tuple[tuple[int, ...], ...], str]] = {
    "camera_matrix": (((3, 3),), "float64"),
    "distortion": (((0,), (4,), (5,), (8,)), "float64"),
    "line_delay_s": (((),), "float64"),
    "image_size": (((2,),), "int64"),
    "R_camera_fog": (((3, 3),), "float64"),
    "R_camera_imu": (((3, 3),), "float64"),
    "R_camera_body": (((3, 3),), "float64"),
}
KERNEL_ATOL = 1e-5

Progress = Callable[[int, int], None]
Frames = NDArray[np.uint8] | Iterable[NDArray[np.uint8]]
FrameArrays = tuple[NDArray[Any], NDArray[Any], NDArray[Any] | None]  # blurred, kernels, sharp


def _sequence_name_pattern() -> re.Pattern[str]:
    each = split_layout()["root"]["members"]["sequences"]["each"]
    return re.compile(each["pattern"])


def _compressed(shape: tuple[int, ...], chunks: tuple[int, ...] | None = None) -> dict[str, Any]:
    """Dataset creation options: gzip + shuffle, or nothing for small arrays."""
    if chunks is None and int(np.prod(shape)) < _SMALL:
        return {}
    return {
        "chunks": chunks if chunks is not None else True,
        "compression": "gzip",
        "compression_opts": GZIP_LEVEL,
        "shuffle": True,
    }


def _attr(value: Any) -> Any:
    """A Python value as an HDF5 attribute that h5py, MATLAB and HDFView read."""
    if isinstance(value, Mapping | list | tuple):
        return json.dumps(value, default=_json_default)
    if isinstance(value, bool | np.bool_):
        return int(value)
    if isinstance(value, Path):
        return str(value)
    return value


def _json_default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"cannot store {type(value).__name__} as JSON")


def _frame_iter(
    frames: Frames, n: int, what: str
) -> tuple[tuple[int, ...], np.dtype[Any], Iterator[NDArray[Any]]]:
    """The per-frame shape, dtype and an iterator over frames of an array or an iterable."""
    if isinstance(frames, np.ndarray):
        if frames.shape[0] != n:
            raise SplitError(f"{what}: {frames.shape[0]} frames, but t_exposure has {n}")
        return frames.shape[1:], frames.dtype, iter(frames)
    it = iter(frames)
    try:
        first = np.asarray(next(it))
    except StopIteration as err:
        raise SplitError(f"{what}: the iterator yielded no frame; expected {n}") from err
    return first.shape, first.dtype, itertools.chain([first], it)


class SplitWriter:
    """Writes one split file; a context manager.

    Args:
        path: the ``.h5`` file to write (replaced if it exists).
        split: the split's name (``Sp05``, ``SensoRHex``, ``zoom``, …).
        source: ``"recorded"``, ``"simulated"`` or ``"imported"``.
        description: free text stored in the root attributes.

    Raises:
        SplitError: a bad option.
        OutputError: the file cannot be created or written (its folder, a full disk).
    """

    def __init__(
        self, path: str | os.PathLike[str], *, split: str, source: str, description: str = ""
    ) -> None:
        allowed = split_layout()["root"]["attrs"]["source"]["enum"]
        if source not in allowed:
            raise SplitError(f"{path}: source {source!r} is not one of {', '.join(allowed)}")
        self.path = Path(path)
        self._partial = temporary_path(self.path)
        self._names: list[str] = []
        self._calibrated = False
        self._file: h5py.File | None = None
        with self._disk():
            self._file = h5py.File(self._partial, "w", track_order=True)
            attrs = self._file.attrs
            attrs["format"] = FORMAT
            attrs["format_version"] = np.int64(format_version())
            attrs["split"] = split
            attrs["source"] = source
            attrs["lbds_version"] = lbds_version()
            attrs["software_versions"] = json.dumps(software_versions())
            attrs["created"] = (
                datetime.now(UTC).replace(microsecond=0).isoformat().replace("+00:00", "Z")
            )
            attrs["description"] = description
            self._file.create_group("sequences", track_order=True)

    @contextlib.contextmanager
    def _disk(self) -> Iterator[None]:
        """Turn a failed write into :class:`OutputError`, removing the unfinished file."""
        try:
            yield
        except (OSError, RuntimeError) as err:
            cause = _os_error_of(err)
            if cause is None:
                raise
            self.abort()
            raise os_error(cause, self.path) from err

    @property
    def file(self) -> h5py.File:
        if self._file is None:
            raise SplitError(f"{self.path}: the writer is closed; open a new SplitWriter")
        return self._file

    def __enter__(self) -> "SplitWriter":
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def close(self) -> None:
        """Finish the file: check it is complete, close it and move it to ``path``.

        Raises:
            SplitError: no calibration or no sequence was written (the partial file is removed).
            OutputError: the file cannot be finished (a full disk); it is removed and an
                existing ``path`` is untouched.
        """
        if self._file is None:
            return
        missing = [
            what
            for what, ok in (
                ("write_calibration()", self._calibrated),
                ("add_sequence()", bool(self._names)),
            )
            if not ok
        ]
        if missing:
            self.abort()
            raise SplitError(
                f"{self.path}: not written: call {' and '.join(missing)} before closing"
            )
        try:
            with self._disk():
                self._file.close()
                self._file = None
                os.replace(self._partial, self.path)
        except BaseException:  # whatever it was, the unfinished file must not stay
            self.abort()
            raise
        log.info("wrote split %s: %d sequences", self.path, len(self._names))

    def abort(self) -> None:
        """Close and delete the unfinished file (a close that fails, a full disk, is ignored)."""
        if self._file is not None:
            try:
                self._file.close()
            except (OSError, RuntimeError) as err:
                log.debug("%s: closing the unfinished file failed: %s", self._partial, err)
            self._file = None
        self._partial.unlink(missing_ok=True)

    def write_calibration(
        self,
        *,
        camera_matrix: ArrayLike,
        distortion: ArrayLike,
        image_size: ArrayLike,
        R_camera_fog: ArrayLike,  # noqa: N803
        R_camera_imu: ArrayLike,  # noqa: N803
        R_camera_body: ArrayLike,  # noqa: N803
        lens_model: str = "radtan",
        line_delay_s: float = 0.0,
    ) -> None:
        """Write ``/calibration``: the camera (as :class:`lbds.schemas.camera.Camera` reads it)
        and the sensors' mounting.

        Args:
            camera_matrix: (3, 3) K, pixels.
            distortion: (0,), (4,), (5,) or (8,) the lens model's coefficients (OpenCV
                ``k1 k2 p1 p2 [k3 [k4 k5 k6]]`` for radtan, ``k1 k2 k3 k4`` for fisheye).
            image_size: (2,) (width, height), pixels.
            R_camera_fog, R_camera_imu, R_camera_body: (3, 3) rotations from sensor axes to
                camera axes.
            lens_model: ``"pinhole"``, ``"radtan"`` or ``"fisheye"``.
            line_delay_s: rolling-shutter delay from one row's exposure start to the next's;
                0 for a global shutter.

        Raises:
            SplitError: a shape that does not fit, or a camera the model refuses (the
                distortion count of the lens model, a line delay outside [0, 1) s).
        """
        values = {
            "camera_matrix": camera_matrix,
            "distortion": distortion,
            "line_delay_s": line_delay_s,
            "image_size": image_size,
            "R_camera_fog": R_camera_fog,
            "R_camera_imu": R_camera_imu,
            "R_camera_body": R_camera_body,
        }
        if self._calibrated:
            raise SplitError(f"{self.path}: write_calibration() called twice")
        arrays = {}
        for name, value in values.items():
            shapes, dtype = CALIBRATION_SHAPES[name]
            array = np.asarray(value)
            if name == "distortion":
                array = array.ravel()
            if array.shape not in shapes:
                need = " or ".join(str(shape) for shape in shapes)
                raise SplitError(
                    f"{self.path}: calibration {name} has shape {array.shape}, need {need}"
                )
            arrays[name] = array.astype(dtype)
        try:
            Camera.from_calibration(
                {
                    "camera_matrix": arrays["camera_matrix"],
                    "distortion": arrays["distortion"].tolist(),
                    "lens_model": lens_model,
                    "line_delay_s": float(arrays["line_delay_s"]),
                }
            )
        except RecordingError as err:
            raise SplitError(f"{self.path}: calibration {err}") from err
        with self._disk():
            group = self.file.create_group("calibration")
            for name, array in arrays.items():
                group.create_dataset(name, data=array)
            group.create_dataset("lens_model", data=lens_model, dtype=h5py.string_dtype())
        self._calibrated = True

    def add_sequence(
        self,
        name: str,
        *,
        attrs: Mapping[str, Any],
        blurred: "Frames | EncodedFrames",
        sharp: Frames | None = None,
        t_exposure: ArrayLike,
        blur_px: ArrayLike,
        blur_estimate_px: ArrayLike | None = None,
        kernels: NDArray[np.floating[Any]] | Iterable[NDArray[np.floating[Any]]] | None = None,
        centers: ArrayLike,
        corners_points: ArrayLike,
        corners_offsets: ArrayLike,
        motion: Mapping[str, Mapping[str, ArrayLike]],
        trigger_index: ArrayLike | None = None,
        sync_attrs: Mapping[str, Any] | None = None,
        progress: Progress | None = None,
    ) -> None:
        """Write ``/sequences/<name>``, streaming frames and kernels one frame at a time.

        Args:
            name: the sequence's name (letters, digits, ``_ . + -``).
            attrs: scene, speed (m/s), exposure (s), frame_rate (Hz), source_recording,
                source_checksum (sha256 hex of the .mcap); extra keys are stored too.
            blurred: (N, H, W[, 3]) uint8, or an iterable of N (H, W[, 3]) frames; or
                :class:`EncodedFrames` (then neither ``sharp`` nor ``kernels`` nor
                ``blur_estimate_px``: the frames carry them).
            sharp: the sharp references, like ``blurred``, or None.
            t_exposure: (N, 2) exposure start and end, seconds on the rig timeline.
            blur_px: (N,) largest blur extent from the PSF, pixels.
            blur_estimate_px: (N,) the §3.3 estimate, pixels (NaN where not estimated).
            kernels: (N, Gy, Gx, kh, kw) float, or an iterable of N (Gy, Gx, kh, kw); each
                kernel ≥ 0 and summing to 1 within 1e-5. Stored as float32.
            centers: (Gy, Gx, 2) pixel (x, y) centre of each kernel's region.
            corners_points: (M, 2) ground-truth corners, pixel (x, y), frame after frame.
            corners_offsets: (N + 1,) frame i's corners are points[offsets[i]:offsets[i + 1]].
            motion: per stream (fog, imu, mocap, …), per field, (T, ...) arrays, with ``t`` (T,)
                seconds on the rig timeline, nondecreasing.
            trigger_index: (N,) rail sets: each frame's trigger position k (-1 where free-running);
                None for a free-running camera (then not written).
            sync_attrs: attributes of the ``sync`` group (clock maps, quality); dicts and
                lists are stored as JSON text.
            progress: called as ``progress(done, total)`` after each frame is written.

        Raises:
            SplitError: an input does not follow the layout (the message names it).
            OutputError: the file cannot be written (a full disk); it is removed.
        """
        with self._disk():
            self._add_sequence(
                name, attrs=attrs, blurred=blurred, sharp=sharp, t_exposure=t_exposure,
                blur_px=blur_px, blur_estimate_px=blur_estimate_px, kernels=kernels,
                centers=centers, corners_points=corners_points, corners_offsets=corners_offsets,
                motion=motion, trigger_index=trigger_index, sync_attrs=sync_attrs,
                progress=progress,
            )  # fmt: skip

    def _add_sequence(
        self,
        name: str,
        *,
        attrs: Mapping[str, Any],
        blurred: "Frames | EncodedFrames",
        sharp: Frames | None,
        t_exposure: ArrayLike,
        blur_px: ArrayLike,
        blur_estimate_px: ArrayLike | None,
        kernels: NDArray[np.floating[Any]] | Iterable[NDArray[np.floating[Any]]] | None,
        centers: ArrayLike,
        corners_points: ArrayLike,
        corners_offsets: ArrayLike,
        motion: Mapping[str, Mapping[str, ArrayLike]],
        trigger_index: ArrayLike | None,
        sync_attrs: Mapping[str, Any] | None,
        progress: Progress | None,
    ) -> None:
        """:meth:`add_sequence` without the translation of write errors."""
        where = f"{self.path}: sequence {name}"
        if not _sequence_name_pattern().match(name):
            raise SplitError(f"{where}: bad name; use letters, digits and _ . + - only")
        if name in self._names:
            raise SplitError(f"{where}: written twice; give every sequence its own name")
        missing = [key for key in SEQUENCE_ATTRS if key not in attrs]
        if missing:
            raise SplitError(f"{where}: attrs lack {', '.join(missing)}")
        attr_values = _sequence_attrs(where, attrs)

        t_exp = np.asarray(t_exposure, dtype=np.float64)
        if t_exp.ndim != 2 or t_exp.shape[1] != 2 or t_exp.shape[0] < 1:
            raise SplitError(f"{where}: t_exposure has shape {t_exp.shape}, need (N, 2), N ≥ 1")
        n = t_exp.shape[0]
        if not np.all(t_exp[:, 1] > t_exp[:, 0]):
            bad = int(np.argmin(t_exp[:, 1] > t_exp[:, 0]))
            raise SplitError(f"{where}: t_exposure of frame {bad} does not end after it starts")
        encoded = isinstance(blurred, EncodedFrames)
        if encoded != (blur_estimate_px is None):
            raise SplitError(
                f"{where}: give blur_estimate_px with frames as arrays, none with encoded frames"
            )
        per_frame = {"blur_px": np.asarray(blur_px, dtype=np.float64)}
        if blur_estimate_px is not None:
            per_frame["blur_estimate_px"] = np.asarray(blur_estimate_px, dtype=np.float64)
        if trigger_index is not None:
            per_frame["trigger_index"] = np.asarray(trigger_index, dtype=np.int64)
        for key, value in per_frame.items():
            if value.shape != (n,):
                raise SplitError(f"{where}: {key} has shape {value.shape}, need ({n},)")
        centers_a = np.asarray(centers, dtype=np.float64)
        points = np.asarray(corners_points, dtype=np.float64).reshape(-1, 2)
        offsets = np.asarray(corners_offsets)
        _check_offsets(where, offsets, n, len(points))
        motion_a = _motion_arrays(where, motion)

        group = self.file["sequences"].create_group(name)
        for key, value in attr_values.items():
            group.attrs[key] = value
        frames = group.create_group("frames")
        frames.create_dataset("t_exposure", data=t_exp)
        for key, value in per_frame.items():
            frames.create_dataset(key, data=value)
        psf = group.create_group("psf")
        psf.create_dataset("centers", data=centers_a)
        corners = group.create_group("corners")
        corners.create_dataset("points", data=points, **_compressed(points.shape))
        corners.create_dataset("offsets", data=offsets.astype(np.int64))
        motion_g = group.create_group("motion", track_order=True)
        for stream, fields in motion_a.items():
            stream_g = motion_g.create_group(stream, track_order=True)
            for key, value in fields.items():
                stream_g.create_dataset(key, data=value, **_compressed(value.shape))
        sync = group.create_group("sync")
        for key, value in (sync_attrs or {}).items():
            sync.attrs[key] = _attr(value)

        try:
            estimates = self._write_frames(
                where, frames, psf, n, blurred, sharp, kernels, centers_a, progress
            )
            if encoded:
                frames.create_dataset("blur_estimate_px", data=np.asarray(estimates, np.float64))
        except BaseException:
            with contextlib.suppress(OSError, RuntimeError, KeyError):  # a full disk: abort()
                del self.file["sequences"][name]  # no half-written sequence stays in the file
            raise
        self._names.append(name)
        log.info("%s: wrote %d frames", where, n)

    def _write_frames(
        self,
        where: str,
        frames: h5py.Group,
        psf: h5py.Group,
        n: int,
        blurred: "Frames | EncodedFrames",
        sharp: Frames | None,
        kernels: NDArray[np.floating[Any]] | Iterable[NDArray[np.floating[Any]]] | None,
        centers: NDArray[np.float64],
        progress: Progress | None,
    ) -> list[float]:
        """Write the frames' chunks in order; the §3.3 estimates encoded frames carry."""
        if isinstance(blurred, EncodedFrames):
            if sharp is not None or kernels is not None:
                raise SplitError(f"{where}: encoded frames carry their kernels and sharp frames")
            layout, encoded = blurred.layout, iter(blurred.frames)
        else:
            if kernels is None:
                raise SplitError(f"{where}: give the kernels of the frames")
            layout, encoded = _encoded_arrays(where, n, blurred, sharp, kernels)
        k_shape = layout.kernel_shape
        if len(k_shape) != 4 or k_shape[:2] != centers.shape[:2] or centers.shape[2:] != (2,):
            raise SplitError(
                f"{where}: kernels are {k_shape} per frame and centers {centers.shape}; "
                f"need (Gy, Gx, kh, kw) and (Gy, Gx, 2)"
            )
        outputs = [
            frames.create_dataset(
                "blurred", shape=(n, *layout.shape), dtype=np.uint8,
                **_compressed((), (1, *layout.shape)),
            ),
            psf.create_dataset(
                "kernels", shape=(n, *k_shape), dtype=np.float32, **_compressed((), (1, *k_shape))
            ),
        ]  # fmt: skip
        if layout.sharp:
            outputs.append(
                frames.create_dataset(
                    "sharp", shape=(n, *layout.shape), dtype=np.uint8,
                    **_compressed((), (1, *layout.shape)),
                )
            )  # fmt: skip
        estimates: list[float] = []
        for frame in encoded:
            if len(estimates) >= n:
                raise SplitError(f"{where}: blurred and kernels must both give {n} frames")
            for dataset, chunk in zip(outputs, frame.chunks, strict=True):
                dataset.id.write_direct_chunk((len(estimates),) + (0,) * (dataset.ndim - 1), chunk)
            estimates.append(frame.blur_estimate_px)
            if progress is not None:
                progress(len(estimates), n)
        if len(estimates) != n:
            raise SplitError(f"{where}: got {len(estimates)} frames, but t_exposure has {n}")
        return estimates


@dataclass(frozen=True)
class FrameLayout:
    """The shape of one frame's chunks: (H, W[, 3]) uint8 frames, (Gy, Gx, kh, kw) float32
    kernels, and whether a sharp reference goes with each."""

    shape: tuple[int, ...]
    kernel_shape: tuple[int, ...]
    sharp: bool

    def encode(
        self,
        where: str,
        i: int,
        image: NDArray[Any],
        kernels: NDArray[Any],
        sharp: NDArray[Any] | None = None,
        blur_estimate_px: float = float("nan"),
    ) -> "EncodedFrame":
        """Frame ``i``'s chunks checked against the layout and deflated as the file stores them.

        Raises:
            SplitError: a chunk that does not fit the layout, or kernels that are not ≥ 0 and
                summing to 1 within :data:`KERNEL_ATOL`.
        """
        image = np.asarray(image)
        if image.shape != self.shape or image.dtype != np.uint8:
            raise SplitError(f"{where}: blurred frame {i} is {image.dtype} {image.shape}")
        k = np.asarray(kernels, dtype=np.float32)
        _check_kernels(where, k, self.kernel_shape, i)
        chunks = [image, k]
        if self.sharp:
            if sharp is None or np.shape(sharp) != self.shape:
                raise SplitError(f"{where}: sharp frame {i} is missing or not {self.shape}")
            chunks.append(np.asarray(sharp, dtype=np.uint8))
        return EncodedFrame([_deflated(chunk) for chunk in chunks], float(blur_estimate_px))


@dataclass(frozen=True)
class EncodedFrame:
    """One frame as the file stores it: its chunks (blurred, kernels[, sharp]) deflated, and its
    §3.3 estimate (pixels, NaN where not estimated)."""

    chunks: list[bytes]
    blur_estimate_px: float


@dataclass(frozen=True)
class EncodedFrames:
    """A sequence's frames already encoded (:meth:`FrameLayout.encode`), in order: what
    :meth:`SplitWriter.add_sequence` takes as ``blurred`` (with neither ``sharp`` nor ``kernels``,
    and ``blur_estimate_px`` None: each frame carries its own)."""

    layout: FrameLayout
    frames: Iterable[EncodedFrame]


def _encoded_arrays(
    where: str,
    n: int,
    blurred: Frames,
    sharp: Frames | None,
    kernels: NDArray[np.floating[Any]] | Iterable[NDArray[np.floating[Any]]],
) -> tuple[FrameLayout, Iterator[EncodedFrame]]:
    """The layout of frames given as arrays, and the frames encoded on a pool of threads."""
    shape, dtype, blurred_it = _frame_iter(blurred, n, f"{where}: blurred")
    if dtype != np.uint8 or len(shape) not in (2, 3) or (len(shape) == 3 and shape[2] != 3):
        raise SplitError(f"{where}: blurred frames are {dtype} {shape}, need uint8 (H, W[, 3])")
    sharp_it: Iterator[NDArray[Any]] = iter(())
    if sharp is not None:
        s_shape, s_dtype, sharp_it = _frame_iter(sharp, n, f"{where}: sharp")
        if s_shape != shape or s_dtype != np.uint8:
            raise SplitError(
                f"{where}: sharp frames are {s_dtype} {s_shape}; need uint8 {shape}, as blurred"
            )
    k_shape, _, kernel_it = _frame_iter(kernels, n, f"{where}: kernels")  # type: ignore[arg-type]
    layout = FrameLayout(shape, k_shape, sharp is not None)

    def frames() -> Iterator[FrameArrays]:
        """Each frame's arrays (blurred, kernels, sharp or None), in order, counted."""
        for done, (image, kernel) in enumerate(itertools.zip_longest(blurred_it, kernel_it)):
            if image is None or kernel is None or done >= n:
                raise SplitError(f"{where}: blurred and kernels must both give {n} frames")
            yield image, kernel, next(sharp_it, None) if layout.sharp else None
        if layout.sharp and next(sharp_it, None) is not None:
            raise SplitError(f"{where}: sharp gave more than {n} frames")

    def encoded(i: int, arrays: FrameArrays) -> EncodedFrame:
        image, kernel, reference = arrays
        return layout.encode(where, i, image, kernel, reference)

    return layout, _in_threads(encoded, frames())


def _os_error_of(err: OSError | RuntimeError) -> OSError | None:
    """The operating system's error behind an h5py error, None when there is none.

    h5py raises ``OSError`` (with ``errno``) when a write fails, but ``RuntimeError`` when closing
    the file fails; HDF5's message then says ``errno = 28, error message = 'No space left …'``.
    """
    if isinstance(err, OSError):
        return err
    found = re.search(r"errno = (\d+)", str(err))
    if found is None:
        return None
    code = int(found.group(1))
    return OSError(code, os.strerror(code))


def _deflated(chunk: NDArray[Any]) -> bytes:
    """One chunk as HDF5's shuffle and deflate filters store it (for ``write_direct_chunk``)."""
    raw = np.ascontiguousarray(chunk)
    if raw.itemsize > 1:  # shuffle: the elements' first bytes, then their second bytes, …
        raw = np.ascontiguousarray(raw.reshape(-1).view(np.uint8).reshape(-1, raw.itemsize).T)
    return zlib.compress(raw.tobytes(), FRAME_GZIP_LEVEL)


def _in_threads(
    encode: Callable[[int, FrameArrays], EncodedFrame],
    frames: Iterator[FrameArrays],
) -> Iterator[EncodedFrame]:
    """Each frame encoded on a pool of threads (zlib releases the GIL), in order.

    At most two frames per thread are in flight, so memory stays bounded.
    """
    workers = max(1, min(4, os.cpu_count() or 1))
    pending: collections.deque[concurrent.futures.Future[EncodedFrame]] = collections.deque()
    with concurrent.futures.ThreadPoolExecutor(workers, thread_name_prefix="deflate") as pool:
        for i, arrays in enumerate(frames):
            pending.append(pool.submit(encode, i, arrays))
            if len(pending) >= 2 * workers:
                yield pending.popleft().result()
        while pending:
            yield pending.popleft().result()


def _sequence_attrs(where: str, attrs: Mapping[str, Any]) -> dict[str, Any]:
    """The sequence attributes as HDF5 values, checked against the layout's rules."""
    rules = split_layout()["root"]["members"]["sequences"]["each"]["node"]["attrs"]
    out: dict[str, Any] = {}
    for key, value in attrs.items():
        cast = SEQUENCE_ATTRS.get(key)
        if cast is None:
            out[key] = _attr(value)
            continue
        try:
            out[key] = cast(value)
        except (TypeError, ValueError) as err:
            raise SplitError(
                f"{where}: attribute {key} = {value!r} is not a {cast.__name__}"
            ) from err
        pattern = rules[key].get("pattern")
        if pattern is not None and not re.match(pattern, out[key]):
            raise SplitError(f"{where}: attribute {key} = {value!r} does not match {pattern}")
    return out


def _check_kernels(where: str, k: NDArray[np.float32], shape: tuple[int, ...], i: int) -> None:
    if k.shape != shape:
        raise SplitError(f"{where}: kernels of frame {i} have shape {k.shape}, need {shape}")
    sums = k.sum(axis=(2, 3), dtype=np.float64)
    bad = ~np.isfinite(sums) | (np.abs(sums - 1.0) > KERNEL_ATOL) | (k.min(axis=(2, 3)) < 0)
    if bad.any():
        gy, gx = (int(v) for v in np.argwhere(bad)[0])
        raise SplitError(
            f"{where}: kernel ({gy}, {gx}) of frame {i} sums to {sums[gy, gx]:.6g} or is negative; "
            f"kernels must be ≥ 0 and sum to 1 within {KERNEL_ATOL:g}"
        )


def _check_offsets(where: str, offsets: NDArray[Any], n: int, m: int) -> None:
    if offsets.shape != (n + 1,) or not np.issubdtype(offsets.dtype, np.integer):
        raise SplitError(
            f"{where}: corners_offsets is {offsets.dtype} {offsets.shape}, need int ({n + 1},)"
        )
    if offsets[0] != 0 or offsets[-1] != m or np.any(np.diff(offsets) < 0):
        raise SplitError(
            f"{where}: corners_offsets must start at 0, never decrease and end at M = {m} "
            f"(the number of corners_points)"
        )


def _motion_arrays(
    where: str, motion: Mapping[str, Mapping[str, ArrayLike]]
) -> dict[str, dict[str, NDArray[Any]]]:
    out: dict[str, dict[str, NDArray[Any]]] = {}
    field_pattern = re.compile(r"^[A-Za-z0-9_]+$")
    for stream, fields in motion.items():
        if not field_pattern.match(stream):
            raise SplitError(f"{where}: motion stream {stream!r}: use letters, digits and _ only")
        if "t" not in fields:
            raise SplitError(f"{where}: motion stream {stream} has no 't' (seconds) array")
        t = np.asarray(fields["t"], dtype=np.float64)
        if t.ndim != 1 or np.any(np.diff(t) < 0):
            raise SplitError(f"{where}: motion/{stream}/t must be 1-D and nondecreasing")
        arrays = {"t": t}
        for key, value in fields.items():
            if key == "t":
                continue
            if not field_pattern.match(key):
                raise SplitError(f"{where}: motion field {stream}/{key!r}: use letters, digits, _")
            array = np.asarray(value)
            if array.dtype.kind not in "biuf" or array.shape[:1] != t.shape:
                raise SplitError(
                    f"{where}: motion/{stream}/{key} is {array.dtype} {array.shape}; "
                    f"need numbers with {len(t)} rows like t"
                )
            arrays[key] = array
        out[stream] = arrays
    return out
