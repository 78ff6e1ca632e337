"""Running work units (in a worker): deblur each frame, score it by FD-AROC and quality.

A unit reads its frames through the split loader, restores them with its method
(:mod:`lbds.tools.restoration`, the multi-image partner registered by
:mod:`lbds.tools.restoration.registration`; a method of yours in its own process,
:mod:`~lbds.tools.benchmark.isolation`), checks the result and clips it to ``[0, 1]``
(:func:`~lbds.tools.benchmark.isolation.checked_image`) and scores it with
:mod:`lbds.tools.metrics`; only numbers and thumbnails come back (package docstring).
"""

from __future__ import annotations

import base64
import functools
import logging
import math
import time
from collections.abc import Mapping, Sequence
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from lbds.dataset.split import Frame, Split, open_split
from lbds.dataset.split import Sequence as SplitSequence
from lbds.schemas.errors import ConfigError, SplitError
from lbds.tools import restoration
from lbds.tools.arrays import AnyFloatArray, FloatArray, as_unit_float
from lbds.tools.benchmark.isolation import (
    DEFAULT_TIMEOUT_S,
    call_method,
    checked_image,
    prepare_method,
    where,
)
from lbds.tools.benchmark.plan import Unit, partner_frame
from lbds.tools.benchmark.registry import (
    REFERENCE_TRACK,
    Method,
    MethodInput,
    available_methods,
    load_method,
)
from lbds.tools.metrics import SsimReference, ncc, psnr, roc_curve
from lbds.tools.restoration import registration

__all__ = ["THUMBNAIL_WIDTH", "group_units", "run_unit", "run_units"]

log = logging.getLogger(__name__)

#: Width (px) of the sample thumbnails a unit returns.
THUMBNAIL_WIDTH = 320


# --------------------------------------------------------------------------------------------
# restoring one frame
# --------------------------------------------------------------------------------------------


def _as_unit_float(image: npt.NDArray[Any]) -> npt.NDArray[np.float32]:
    """A split's 8-bit frame as float32 in ``[0, 1]``."""
    out: npt.NDArray[np.float32] = as_unit_float(image, "blurred", dtype=np.float32)
    return out


#: Gyro samples kept either side of an exposure for a gyro-aided method, seconds.
GYRO_MARGIN_S = 0.05


@functools.cache
def _method(name: str, spec: str | None) -> Method:
    """The unit's method, loaded once per process (a worker finds it by name or by spec)."""
    if spec is not None:
        return load_method(spec)
    known = available_methods()
    if name not in known:
        raise ConfigError(f"method {name!r} is not registered in this worker; install it there")
    return known[name]


def _method_input(method: Method, frame: Frame, seq: SplitSequence, split: Split) -> MethodInput:
    """What ``method``'s track gives it of ``frame`` (:mod:`lbds.tools.benchmark.registry`)."""
    image = _as_unit_float(frame.blurred)
    where = {"sequence": frame.sequence, "index": frame.index}
    if method.track == "non-blind":
        return MethodInput(
            image, psf=np.asarray(frame.psf), psf_centers=np.asarray(frame.psf_centers), **where
        )
    if method.track == REFERENCE_TRACK:
        if frame.sharp is None:
            raise ConfigError(f"{method.name}: frame {frame.index} has no sharp reference")
        return MethodInput(as_unit_float(frame.sharp, "sharp", dtype=np.float32), **where)
    if method.track == "gyro-aided":
        camera = split.camera
        t, rates = _gyro(seq, split.calibration)
        start, end = (float(v) for v in frame.t_exposure)
        readout = camera.line_delay_s * camera.image_size[1]
        inside = (t >= start - GYRO_MARGIN_S) & (t <= end + readout + GYRO_MARGIN_S)
        t, first = np.unique(t[inside], return_index=True)  # sorted, a repeated stamp once
        return MethodInput(
            image, gyro_t_s=t, gyro_rates=rates[inside][first],
            t_exposure_s=np.asarray(frame.t_exposure, dtype=np.float64), camera=camera, **where,
        )  # fmt: skip
    return MethodInput(image, **where)


def _deblur(
    unit: Unit,
    frame: Frame,
    seq: SplitSequence,
    split: Split,
    params: Mapping[str, Any],
    *,
    timeout_s: float,
) -> Any:
    """``frame`` restored by the unit's (single-frame) method, as it returned it."""
    method = _method(unit.method, unit.method_spec)
    given = _method_input(method, frame, seq, split)
    return call_method(method, given, params, timeout_s=timeout_s)


def _gyro(
    seq: SplitSequence, calibration: Mapping[str, npt.NDArray[Any]]
) -> tuple[FloatArray, FloatArray]:
    """The sequence's gyro samples ``t`` (T,) and rates in camera axes (T, 3); empty if none.

    The stream and field are :func:`lbds.tools.restoration.registration.rate_field`'s choice.
    """
    found = registration.rate_field({s: seq.motion_shapes(s) for s in seq.streams})
    if found is None:
        return np.zeros(0), np.zeros((0, 3))
    stream, name = found
    samples = seq.motion_stream(stream, [name])
    rates = registration.to_camera_axes(stream, samples[name], calibration)
    return np.asarray(samples["t"]), rates


def _register_by_gyro(
    image: AnyFloatArray,
    reference: AnyFloatArray,
    frame: Frame,
    other: Frame,
    seq: SplitSequence,
    calibration: Mapping[str, npt.NDArray[Any]],
) -> AnyFloatArray:
    """``image`` (taken as ``other``) in ``frame``'s view: the gyro's rotation between the two
    mid-exposure instants, then the alignment (ECC) to ``reference`` (``frame``'s own image) for
    what translation moved; unregistered (with a warning) where the gyro does not cover them.
    """
    t, rates = _gyro(seq, calibration)
    warped = registration.register_by_rotation(
        image,
        t,
        rates,
        float(np.mean(frame.t_exposure)),
        float(np.mean(other.t_exposure)),
        calibration["camera_matrix"],
    )
    if warped is None:
        log.warning(
            "%s frame %d: no gyro rates around both exposures; mid uses frame %d unregistered",
            frame.sequence,
            frame.index,
            other.index,
        )
        return image
    refined = registration.refine_by_image(reference, warped)
    return warped if refined is None else refined


def _deblur_mid(unit: Unit, split: Split, frame: Frame, params: Mapping[str, Any]) -> AnyFloatArray:
    """``frame`` restored by multi-image deblurring with its partner (package docstring)."""
    image = _as_unit_float(frame.blurred)
    seq = split.sequences[frame.sequence]
    if frame.trigger_index >= 0:
        if unit.partner_path is None:
            raise SplitError(f"{split.path}: frame {frame.index} is a rail frame without partner")
        other = partner_frame(split, open_split(unit.partner_path), frame)
        second = registration.register_by_corners(
            _as_unit_float(other.blurred), frame.corners, other.corners
        )
    else:
        j = frame.index + 1 if frame.index + 1 < len(seq) else frame.index - 1
        if j < 0:  # a one-frame sequence: the method on that frame alone
            return _multi_image([image], [np.asarray(frame.psf)], frame, params)
        other = seq[j]
        second = _register_by_gyro(
            _as_unit_float(other.blurred), image, frame, other, seq, split.calibration
        )
    psf_a, psf_b = np.array(frame.psf), np.array(other.psf)  # copies, as every method gets
    if psf_a.shape[:2] != psf_b.shape[:2]:
        raise SplitError(
            f"{split.path}: {frame.sequence} frame {frame.index} has a {psf_a.shape[:2]} PSF grid, "
            f"its mid partner {psf_b.shape[:2]}; mid needs the same grid in both"
        )
    return _multi_image([image, second], [psf_a, psf_b], frame, params)


def _multi_image(
    images: Sequence[AnyFloatArray],
    psf_grids: Sequence[npt.NDArray[Any]],
    frame: Frame,
    params: Mapping[str, Any],
) -> AnyFloatArray:
    """Multi-image deblurring of registered frames with their PSF grids (Gy, Gx, kh, kw)."""
    if psf_grids[0].shape[:2] == (1, 1):
        return restoration.multi_image(images, [g[0, 0] for g in psf_grids], **params)
    return restoration.spatially_varying_multi(images, psf_grids, frame.psf_centers, **params)


# --------------------------------------------------------------------------------------------
# scoring and the unit's result
# --------------------------------------------------------------------------------------------


def _thumbnail(image: npt.NDArray[Any]) -> str:
    """A PNG of at most :data:`THUMBNAIL_WIDTH` px width, base64."""
    arr = np.asarray(image)
    if arr.dtype != np.uint8:
        arr = np.rint(np.clip(arr, 0.0, 1.0) * 255.0).astype(np.uint8)
    if arr.shape[1] > THUMBNAIL_WIDTH:
        height = max(1, round(arr.shape[0] * THUMBNAIL_WIDTH / arr.shape[1]))
        arr = cv2.resize(arr, (THUMBNAIL_WIDTH, height), interpolation=cv2.INTER_AREA)
    if arr.ndim == 3:
        arr = cv2.cvtColor(arr, cv2.COLOR_RGB2BGR)
    ok, data = cv2.imencode(".png", arr)
    if not ok:
        raise SplitError("cannot encode a thumbnail PNG")
    return base64.b64encode(data.tobytes()).decode("ascii")


def _finite(value: float) -> float | None:
    """``value``, or None (JSON's null) when it is infinite or NaN."""
    return value if math.isfinite(value) else None


def _score_detectors(
    unit: Unit, restored: npt.NDArray[np.float32], corners: FloatArray, blur_px: float
) -> dict[str, Any]:
    """Per detector of the unit: FD-AROC, MinDist and the ROC; None without corners."""
    scores: dict[str, Any] = {}
    for detector in unit.detectors:
        if len(corners) == 0:
            scores[detector] = None
            continue
        curve = roc_curve(
            restored,
            corners,
            blur_px=blur_px,
            detector=detector,
            n_thresholds=unit.n_thresholds,
            thresholds="fixed" if unit.thresholds == "fixed" else "sweep",
            cap_radius=unit.cap_radius,
            protocol="thesis" if unit.protocol == "thesis" else "lbds",
        )
        scores[detector] = {
            "fd_aroc": curve.fd_aroc,
            "min_dist": curve.min_dist,
            "fpr": curve.fpr.round(6).tolist(),
            "tpr": curve.tpr.round(6).tolist(),
        }
    return scores


def run_unit(unit: Unit) -> dict[str, Any]:
    """Deblur a unit's frames and score them with every detector (runs in a worker).

    Returns:
        A JSON-ready dict: the unit's identity, per frame its scores (``fd_aroc``, ``min_dist``,
        ``fpr`` and ``tpr`` per detector; ``psnr``, ``ssim``, ``ncc`` where a sharp reference
        exists; ``seconds``), and thumbnails if asked for.
    """
    return run_units([unit])[0]


def group_units(units: Sequence[Unit]) -> list[list[Unit]]:
    """The units that share a split, sequence and frames (one per method), in plan order."""
    groups: dict[tuple[str, str, tuple[int, ...]], list[Unit]] = {}
    for unit in units:
        groups.setdefault((unit.path, unit.sequence, unit.frames), []).append(unit)
    return list(groups.values())


def run_units(
    units: Sequence[Unit], *, method_timeout_s: float = DEFAULT_TIMEOUT_S
) -> list[dict[str, Any]]:
    """:func:`run_unit` for units of one split, sequence and frames (:func:`group_units`).

    Each frame (its sharp reference, corners and the reference's SSIM statistics) is read and
    prepared once and then restored by every unit's method, so a group costs one read per frame
    instead of one per method. The results are the same as running the units one by one.

    Args:
        units: the group.
        method_timeout_s: the time limit of one frame of a method of yours, seconds
            (:mod:`~lbds.tools.benchmark.isolation`).

    Returns:
        One result per unit, in order.

    Raises:
        ConfigError: a method failed, overran the limit or returned no image in [0, 1] (one
            line naming it; the traceback, if any, as the error's note).
    """
    if not units:
        return []
    first = units[0]
    if any(
        (u.path, u.sequence, u.frames) != (first.path, first.sequence, first.frames) for u in units
    ):
        raise ConfigError("run_units: units of one group must share split, sequence and frames")
    split = open_split(first.path)
    seq = split.sequences[first.sequence]
    rows: list[list[dict[str, Any]]] = [[] for _ in units]
    samples: list[dict[str, str | None] | None] = [None for _ in units]
    for index in first.frames:
        frame = seq[index]
        corners = np.asarray(frame.corners, dtype=np.float64).reshape(-1, 2)
        reference = SsimReference(frame.sharp) if frame.sharp is not None else None
        for u, unit in enumerate(units):
            params = dict(unit.params)
            prepare_method(_method(unit.method, unit.method_spec), timeout_s=method_timeout_s)
            start = time.perf_counter()
            if unit.method == "mid" and unit.method_spec is None:
                returned: Any = _deblur_mid(unit, split, frame, params)
            else:
                returned = _deblur(unit, frame, seq, split, params, timeout_s=method_timeout_s)
            seconds = time.perf_counter() - start
            restored = checked_image(
                unit.method, returned, shape=frame.blurred.shape, at=where(frame.sequence, index)
            )
            # the sharp reference is scored as a frame without blur, and not against itself
            is_reference = _method(unit.method, unit.method_spec).track == REFERENCE_TRACK
            blur_px = 0.0 if is_reference else frame.blur_px
            row: dict[str, Any] = {"index": index, "blur_px": blur_px, "seconds": seconds}
            if frame.sharp is not None and reference is not None and not is_reference:
                row["psnr"] = _finite(psnr(frame.sharp, restored))
                row["ssim"] = reference.score(restored)
                row["ncc"] = ncc(frame.sharp, restored)
            row["detectors"] = _score_detectors(unit, restored, corners, blur_px)
            rows[u].append(row)
            if unit.sample and samples[u] is None:
                samples[u] = {
                    "blurred": _thumbnail(frame.blurred),
                    "restored": _thumbnail(restored),
                    "sharp": _thumbnail(frame.sharp) if frame.sharp is not None else None,
                }
    return [
        {
            "key": unit.key,
            "split": unit.split,
            "sequence": unit.sequence,
            "method": unit.method,
            "frames": rows[u],
            "sample": samples[u],
        }
        for u, unit in enumerate(units)
    ]
