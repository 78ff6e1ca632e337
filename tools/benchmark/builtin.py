"""The built-in methods, one per row of the thesis's tables plus a baseline for each new track.

Registered as the plugins are (:func:`lbds.tools.benchmark.registry.method`; also declared as
``lbds.methods`` entry points in lbds's ``pyproject.toml``):

* ``none`` (blind): the blurred frame itself, "No-DB";
* ``wiener``, ``rl``, ``krishnan`` (non-blind): :mod:`lbds.tools.restoration` with the split's
  PSF; a 1×1 grid runs the plain method, a larger one its spatially varying version
  (:mod:`lbds.tools.restoration.varying`: R-L on one global blur model cut at the cells'
  midpoints, Wiener and Krishnan–Fergus per cell with one kernel support of context, blended
  bilinearly; version 2 since these replaced the independent tiles, so cached version-1 results
  are not mixed with them);
* ``mid`` (non-blind): multi-image deblurring with the partner frame; the benchmark's units run
  it themselves (:mod:`lbds.tools.benchmark.units`), since the partner comes from the plan;
* ``gyro-rl`` (gyro-aided): PSFs made from the gyro's rotation over the exposure through the
  camera model (rotation only, :func:`lbds.dataset.psf.psf_grid` on a ``rows × cols`` grid,
  each grid row over its own window under a rolling shutter), then spatially varying R-L;
* ``blind-rl`` (blind): a linear blur estimated from the image (its direction by
  :func:`lbds.dataset.blur_measure.blur_direction_rad`, its length by
  :func:`lbds.tools.restoration.blind.blur_length_px`),
  then R-L with that :func:`lbds.dataset.psf.linear_psf`;
* ``sharp`` (reference): the split's sharp reference, scored as a frame without blur (not a
  method: the row that says what the metric gives a frame with no motion).
"""

from __future__ import annotations

import logging
from dataclasses import replace
from typing import Any

import numpy as np
import numpy.typing as npt

from lbds.dataset import blur_measure, exposure_motion
from lbds.dataset import psf as psf_model
from lbds.schemas.errors import ConfigError, InputError
from lbds.tools import restoration
from lbds.tools.benchmark.registry import Method, MethodInput, method, method_from_function
from lbds.tools.restoration import blind

__all__ = ["BUILT_IN", "SINGLE_FRAME"]

log = logging.getLogger(__name__)

#: The single-frame non-blind methods and the :mod:`lbds.tools.restoration` function of each.
SINGLE_FRAME: dict[str, str] = {
    "wiener": "wiener",
    "rl": "richardson_lucy",
    "krishnan": "krishnan_fergus",
}


def _non_blind(name: str, frame: MethodInput, params: dict[str, Any]) -> npt.NDArray[Any]:
    if frame.psf is None or frame.psf_centers is None:
        raise ConfigError(f"{name} is non-blind: it needs the split's PSFs")
    grid = np.asarray(frame.psf)
    if grid.shape[:2] == (1, 1):
        function = getattr(restoration, name)
        result: npt.NDArray[Any] = function(frame.image, grid[0, 0], **params)
        return result
    if name == "richardson_lucy":  # one global model, applied tile by tile (filter flow)
        return restoration.richardson_lucy_varying(frame.image, grid, frame.psf_centers, **params)
    return restoration.spatially_varying(name, frame.image, grid, frame.psf_centers, **params)


@method(track="blind", label="No-DB", version="1")
def none(frame: MethodInput) -> npt.NDArray[Any]:
    """The blurred frame, unchanged: the row every method is compared with."""
    return frame.image


@method(track="non-blind", defaults={"nsr": 0.01}, label="Wiener", version="2")
def wiener(frame: MethodInput, **params: Any) -> npt.NDArray[Any]:
    """Wiener deconvolution with the split's PSFs (:func:`lbds.tools.restoration.wiener`)."""
    return _non_blind(SINGLE_FRAME["wiener"], frame, params)


@method(track="non-blind", defaults={"iterations": 30}, label="R-L", version="2")
def rl(frame: MethodInput, **params: Any) -> npt.NDArray[Any]:
    """Richardson–Lucy with the split's PSFs (:func:`lbds.tools.restoration.richardson_lucy`)."""
    return _non_blind(SINGLE_FRAME["rl"], frame, params)


@method(
    track="non-blind", defaults={"lam": 2000.0, "alpha": 2.0 / 3.0}, label="Krishnan", version="2"
)
def krishnan(frame: MethodInput, **params: Any) -> npt.NDArray[Any]:
    """Krishnan–Fergus with the split's PSFs (:func:`lbds.tools.restoration.krishnan_fergus`)."""
    return _non_blind(SINGLE_FRAME["krishnan"], frame, params)


@method(
    track="non-blind",
    defaults={"mode": "rl", "iterations": 30, "nsr": 0.003},
    label="MID",
    version="2",
)
def mid(frame: MethodInput, **params: Any) -> npt.NDArray[Any]:
    """Multi-image deblurring: run by the benchmark's units, which find the partner frame."""
    raise ConfigError("mid needs a partner frame; it runs inside lbds bench only")


@method(
    track="gyro-aided",
    defaults={"iterations": 30, "rows": 3, "cols": 3},
    label="Gyro R-L",
    version="2",
    name="gyro-rl",
)
def gyro_rl(frame: MethodInput, *, iterations: int, rows: int, cols: int) -> npt.NDArray[Any]:
    """R-L with PSFs drawn from the gyro's rotation over the exposure (module docstring): the
    exposure's motion as ``lbds export`` takes it (:func:`lbds.dataset.exposure_motion.
    robot_exposure_motion`, rotation only), each grid row over its own window.

    Without gyro samples over the whole exposure the frame is returned as it is (a warning).
    """
    if (
        frame.gyro_t_s is None
        or frame.gyro_rates is None
        or frame.t_exposure_s is None
        or frame.camera is None
    ):
        raise ConfigError("gyro-rl is gyro-aided: it needs the gyro, the exposure and the camera")
    height, width = frame.image.shape[:2]
    centers = psf_model.tile_centers((width, height), (rows, cols))
    try:
        motion = exposure_motion.robot_exposure_motion(
            frame.t_exposure_s,
            gyro=exposure_motion.GyroTrack.from_rates(frame.gyro_t_s, frame.gyro_rates),
            mocap=None,
            R_camera_body=np.eye(3),
            row_delays_s=exposure_motion.grid_row_delays(frame.camera, centers),
        )
    except InputError as err:
        log.warning("%s frame %d: gyro-rl left it blurred (%s)", frame.sequence, frame.index, err)
        return frame.image
    kernels, grid_centers = psf_model.psf_grid(
        frame.camera, (width, height), motion.stacked()[0], grid=(rows, cols)
    )
    with_psf = replace(frame, psf=kernels, psf_centers=grid_centers)
    return _non_blind(SINGLE_FRAME["rl"], with_psf, {"iterations": iterations})


@method(
    track="blind",
    defaults={"iterations": 30, "max_length_px": 80.0},
    label="Blind R-L",
    version="1",
    name="blind-rl",
)
def blind_rl(frame: MethodInput, *, iterations: int, max_length_px: float) -> npt.NDArray[Any]:
    """R-L with a linear blur estimated from the image alone (:mod:`.restoration.blind`)."""
    angle = blur_measure.blur_direction_rad(frame.image, reference=None)
    length = blind.blur_length_px(frame.image, angle, max_length_px=max_length_px)
    result: npt.NDArray[Any] = restoration.richardson_lucy(
        frame.image, psf_model.linear_psf(length, angle), iterations=iterations
    )
    return result


@method(track="reference", label="Sharp", version="1")
def sharp(frame: MethodInput) -> npt.NDArray[Any]:
    """The sharp reference, scored as a frame without blur (registry docstring, ``reference``)."""
    return frame.image


def _built_in() -> tuple[Method, ...]:
    functions = (none, wiener, rl, krishnan, mid, gyro_rl, blind_rl, sharp)
    return tuple(
        method_from_function(f, name=None, origin="built-in", spec=None) for f in functions
    )


#: The built-in methods, in the order of the report's columns.
BUILT_IN: tuple[Method, ...] = _built_in()
