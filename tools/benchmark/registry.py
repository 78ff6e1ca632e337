"""The benchmark's methods as plugins: the method protocol, the tracks, where methods come from.

A method is a function from one frame and its context to the restored frame::

    from lbds.tools.benchmark import MethodInput, method

    @method(track="non-blind", defaults={"iterations": 10}, version="1.0", label="My R-L")
    def deblur(frame: MethodInput, *, iterations: int) -> np.ndarray:
        ...  # frame.image (H, W) float32 in [0, 1]; return the same shape, float

What a method is given depends on its track (:data:`TRACKS`):

* ``non-blind``: the split's PSF grid ``frame.psf`` (Gy, Gx, kh, kw) with ``frame.psf_centers``
  (Gy, Gx, 2) pixel (x, y);
* ``gyro-aided``: the synchronised gyro over the exposure, ``frame.gyro_t_s`` (T,) seconds on the
  rig timeline and ``frame.gyro_rates`` (T, 3) rad/s in camera axes, ``frame.t_exposure_s`` (2,)
  and the camera model ``frame.camera`` (:class:`lbds.schemas.camera.Camera`), not the PSF;
* ``blind``: the image alone.

One more track, ``reference``, is not a method's: the built-in ``sharp`` row is given the split's
sharp reference (``frames/sharp``) instead of the blurred frame, and is scored as a frame
without blur (the detector's floor is its whole matching radius), so the report shows what the
metric gives a frame with no motion at all; sequences without sharp references leave it out.

Every frame also carries ``sequence`` and ``index``. Methods come from, in this order:

1. the built-in ones (:data:`BUILT_IN`, this package), which are also declared as entry points;
2. Python entry points of the group ``lbds.methods`` (``name = "package.module:function"`` in a
   package's ``pyproject.toml``); the entry point's name is the method's name;
3. ``--method module:function`` or ``--method path/to/file.py:function`` on the command line; the
   method's name is its decorator's ``name``, else the function's name.

A function without :func:`method`'s attributes is refused (its track would be a guess). Two
methods of one name are refused too. Multi-image deblurring (``mid``) is built in only: it needs
a partner frame that the benchmark's plan finds (:mod:`lbds.tools.benchmark.plan`).
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.metadata
import importlib.util
import logging
import sys
import traceback
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from lbds.schemas.camera import Camera
from lbds.schemas.errors import ConfigError

__all__ = [
    "ENTRY_POINT_GROUP",
    "REFERENCE_TRACK",
    "TRACKS",
    "Method",
    "MethodInput",
    "available_methods",
    "load_method",
    "method",
    "method_from_function",
]

log = logging.getLogger(__name__)

#: The tracks, by what a method is given besides the image.
TRACKS: tuple[str, ...] = ("non-blind", "gyro-aided", "blind")
#: The track of the sharp reference's row (module docstring).
REFERENCE_TRACK = "reference"
#: The entry-point group that registers methods.
ENTRY_POINT_GROUP = "lbds.methods"


@dataclass(frozen=True)
class MethodInput:
    """One frame and what its method's track gives it (module docstring).

    Attributes:
        image: (H, W) or (H, W, 3) float32 in [0, 1], the blurred frame (the sharp reference
            for the ``reference`` track).
        sequence, index: where the frame is in its split.
        psf: (Gy, Gx, kh, kw) float32 kernels (non-blind), else None.
        psf_centers: (Gy, Gx, 2) pixel (x, y) of each kernel's region (non-blind), else None.
        gyro_t_s: (T,) gyro sample times, seconds on the rig timeline (gyro-aided), else None.
        gyro_rates: (T, 3) rates in camera axes, rad/s (gyro-aided), else None.
        t_exposure_s: (2,) exposure start and end (gyro-aided), else None.
        camera: the camera model (gyro-aided), else None.
    """

    image: npt.NDArray[np.float32]
    sequence: str = ""
    index: int = 0
    psf: npt.NDArray[np.float32] | None = None
    psf_centers: npt.NDArray[np.floating[Any]] | None = None
    gyro_t_s: npt.NDArray[np.float64] | None = None
    gyro_rates: npt.NDArray[np.float64] | None = None
    t_exposure_s: npt.NDArray[np.float64] | None = None
    camera: Camera | None = None


MethodFunction = Callable[..., npt.NDArray[Any]]


@dataclass(frozen=True)
class Method:
    """A registered method.

    Attributes:
        name: what ``--methods`` and the report call it.
        track: one of :data:`TRACKS`.
        function: ``function(frame: MethodInput, **params)`` → restored frame.
        defaults: its parameters and their default values (``--param NAME.KEY=VALUE``).
        version: the method's version, recorded with every result.
        label: the report's column title.
        origin: where it came from (``built-in``, ``entry point <dist>``, or the spec).
        spec: the ``module:function`` or ``file.py:function`` a worker loads it by (None for
            built-in and entry-point methods, which every process finds by name).
    """

    name: str
    track: str
    function: MethodFunction
    defaults: Mapping[str, Any] = field(default_factory=dict)
    version: str = "0"
    label: str = ""
    origin: str = "built-in"
    spec: str | None = None

    def describe(self) -> dict[str, Any]:
        """Name, version, track, origin and default parameters, as the results record them."""
        return {
            "name": self.name,
            "version": self.version,
            "track": self.track,
            "origin": self.origin,
            "label": self.label or self.name,
            "defaults": dict(self.defaults),
        }


def method(
    *,
    track: str,
    defaults: Mapping[str, Any] | None = None,
    version: str = "0",
    label: str = "",
    name: str = "",
) -> Callable[[MethodFunction], MethodFunction]:
    """Mark a function as a benchmark method (module docstring); returns it unchanged.

    Raises:
        ConfigError: an unknown track.
    """
    if track not in (*TRACKS, REFERENCE_TRACK):
        raise ConfigError(f"method track {track!r}: choose one of {', '.join(TRACKS)}")

    def mark(function: MethodFunction) -> MethodFunction:
        function.lbds_method = {  # type: ignore[attr-defined]
            "track": track,
            "defaults": dict(defaults or {}),
            "version": str(version),
            "label": label,
            "name": name,
        }
        return function

    return mark


def method_from_function(
    function: Any, *, name: str | None, origin: str, spec: str | None
) -> Method:
    """A :class:`Method` from a function marked by :func:`method`.

    Raises:
        ConfigError: the object is not callable or carries no marks.
    """
    marks = getattr(function, "lbds_method", None)
    if not callable(function) or not isinstance(marks, dict):
        raise ConfigError(
            f"{origin}: {function!r} is not a benchmark method; decorate it with "
            "@lbds.tools.benchmark.method(track=...)"
        )
    return Method(
        name=name or marks["name"] or function.__name__,
        track=marks["track"],
        function=function,
        defaults=dict(marks["defaults"]),
        version=marks["version"],
        label=marks["label"],
        origin=origin,
        spec=spec,
    )


def load_method(spec: str) -> Method:
    """The method ``module:function`` or ``path/to/file.py:function`` names.

    Raises:
        ConfigError: not of that form, a missing file or module, no such function, or a function
            that is not marked as a method.
    """
    target, sep, attribute = spec.rpartition(":")
    if not sep or not target or not attribute:
        raise ConfigError(f"--method {spec!r}: give module:function or path/to/file.py:function")
    if target.endswith(".py") or "/" in target or target.startswith("."):
        path = Path(target)
        if not path.is_file():
            raise ConfigError(f"--method {spec}: {path} is not a file")
        digest = hashlib.sha256(str(path.resolve()).encode()).hexdigest()[:16]
        module_name = f"lbds_method_{digest}"  # one module per file, whatever the spec's spelling
        module = sys.modules.get(module_name)
        if module is None:
            loader_spec = importlib.util.spec_from_file_location(module_name, path)
            if loader_spec is None or loader_spec.loader is None:
                raise ConfigError(f"--method {spec}: {path} cannot be imported as Python")
            module = importlib.util.module_from_spec(loader_spec)
            sys.modules[module_name] = module
            try:
                loader_spec.loader.exec_module(module)
            except (Exception, SystemExit) as err:
                del sys.modules[module_name]
                raise _import_failed(spec, str(path), err, own=path) from err
    else:
        try:
            module = importlib.import_module(target)
        except ImportError as err:
            raise ConfigError(f"--method {spec}: cannot import {target} ({err})") from err
        except (Exception, SystemExit) as err:
            raise _import_failed(spec, target, err) from err
    function = getattr(module, attribute, None)
    if function is None:
        raise ConfigError(f"--method {spec}: {target} has no {attribute}")
    return method_from_function(function, name=None, origin=spec, spec=spec)


def _import_failed(
    spec: str, what: str, err: BaseException, *, own: Path | None = None
) -> ConfigError:
    """One line for an error raised while importing a method's module: the ``file:line`` of the
    raise in the file ``own`` (else the innermost frame); the traceback as the error's note."""
    frames = traceback.extract_tb(err.__traceback__)
    mine = [f for f in frames if own is not None and Path(f.filename).resolve() == own.resolve()]
    place = (mine or frames)[-1] if frames else None
    located = f" at {place.filename}:{place.lineno}" if place is not None else ""
    if isinstance(err, SystemExit):
        problem = f"it called sys.exit({err.code!r})"
    else:
        problem = " ".join(f"{type(err).__name__}: {err}".split())[:300]
    error = ConfigError(f"--method {spec}: importing {what} failed{located}: {problem}")
    error.add_note("".join(traceback.format_exception(err)))
    return error


def available_methods() -> dict[str, Method]:
    """The built-in methods and those of the ``lbds.methods`` entry points, by name.

    An entry point that fails to load is left out with a warning (one broken plugin does not
    stop the benchmark of the others); one that repeats a built-in's name and function is the
    built-in itself.
    """
    from lbds.tools.benchmark.builtin import BUILT_IN

    found = {m.name: m for m in BUILT_IN}
    for entry in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        try:
            function = entry.load()
            loaded = method_from_function(
                function, name=entry.name, origin=f"entry point {_distribution(entry)}", spec=None
            )
        except Exception as err:  # any plugin error: skip that plugin
            log.warning("entry point %s = %s: not loaded (%s)", entry.name, entry.value, err)
            continue
        known = found.get(entry.name)
        if known is not None:
            if known.function is not function:
                log.warning(
                    "entry point %s = %s: the name is taken by %s; left out",
                    entry.name, entry.value, known.origin,
                )  # fmt: skip
            continue
        found[entry.name] = loaded
    return found


def _distribution(entry: importlib.metadata.EntryPoint) -> str:
    dist = getattr(entry, "dist", None)
    return f"{dist.name} {dist.version}" if dist is not None else entry.value
