"""``lbds bench``: every deblurring method × detector × split, as cached Dask work units.

The benchmark of the thesis's chapter 5 on the splits (``lbds.dataset.split``)::

    from lbds.tools.bench import run_bench

    run = run_bench(["splits/Sp02.h5", "splits/Sp05.h5"], methods=["none", "wiener", "mid"],
                    detectors=["harris", "fast"], out=Path("report"))
    run.results["splits"]["Sp02"]["harris"]["wiener"]["fd_aroc"]

Conventions (the README's "lbds bench" section repeats them for users):

* **Work unit.** One split × sequence × method × batch of frames (``batch`` frames, default 4).
  A unit reads its frames from the split file itself (workers must see the same file system),
  deblurs them, and evaluates every detector on the deblurred frame inside the unit, so only
  numbers (and one small thumbnail per split and method) travel back.
* **Methods.** ``none`` (the blurred frame, "No-DB"), ``wiener``, ``rl`` (Richardson–Lucy),
  ``krishnan`` (Krishnan–Fergus), ``mid`` (the thesis's multi-image deblurring, two frames), all
  non-blind with the split's PSFs: a 1×1 PSF grid runs the plain method, a larger grid its
  tiled spatially varying version (:mod:`lbds.tools.deblur`). Parameters: :data:`DEFAULT_PARAMS`,
  overridden per method by ``params``.
* **Multi-image.** ``mid`` defaults to multi-frame Richardson–Lucy (``mode="rl"``, 30
  iterations, :func:`lbds.tools.deblur.multi_image`): the thesis's two frames, R-L's positivity
  as the regulariser. ``mode="select"`` is the thesis's own per-frequency selection (eqs.
  2.15–2.18) and ``mode="regularised"`` the multi-frame Wiener filter, both with ``nsr``
  (``--param mid.mode=select``). On the rail splits both linear variants beat Wiener but not
  R-L (their ringing at the pair's shared zeros costs corners); see docs/reproduction.md.
* **Multi-image partner.** Rail frames (``trigger_index >= 0``): the frame with the same trigger
  index in the same scene of the next speed's split (:data:`RAIL_SPLITS`: Sp02 with Sp03, Sp03
  with Sp05, …, Sp11 with Sp13; the last, Sp13, with Sp11), found beside the split by file name
  (``Sp03.h5`` next to ``Sp02.h5``). The frames show the same view; a residual translation is
  taken from their ground-truth corners when that is unambiguous. Free-running frames: the next
  frame of the sequence (the last frame: the previous one), registered by the rotation the
  synchronised gyro gives between the two mid-exposure instants, as the homography
  ``K Rᵀ K⁻¹`` (the partner's PSF grid is used as it is: the rotation between consecutive
  frames moves a kernel by a fraction of a grid cell).
* **Restored frame.** Clipped to ``[0, 1]`` (what a saved 8-bit frame would keep) before the
  detectors and the quality metrics see it.
* **Thresholds** (the rule, ``thresholds="fixed"``, the default). DESIGN.md compares methods "on
  the same frames, detectors and thresholds" and the thesis (§3.4.1) sweeps the detector's
  sensitivity parameter over one set of values, so every method, frame and split of a detector
  is scored at literally the same thresholds (:func:`detector_thresholds`): Harris (and
  Shi-Tomasi, ORB, SIFT) ``n_thresholds - 1`` values spaced geometrically over
  :data:`THRESHOLD_RANGES` (Harris ``1e-1`` down to ``1e-12`` in OpenCV's units for a ``[0, 1]``
  frame; 100 thresholds = a factor 1.29 per step), then ``-inf`` (every candidate); FAST every
  integer score from 254 down to 1 (all of its operating points on an 8-bit frame; a threshold
  between two integers detects the same set), then ``-inf``. A geometric grid treats every
  response scale alike: scaling a method's responses by ``c`` shifts its curve along the same
  grid. ``"sweep"`` (optional) gives each restored frame its own thresholds
  (:func:`lbds.tools.fdaroc.sweep_thresholds`, the detection count growing geometrically from
  1 to all candidates): not the same thresholds across methods, and with 50 000+ candidates
  per 1280×960 frame its 100 steps are coarse where it matters (Sp05 checkerboard, R-L, Harris:
  0.62 against 0.81 with the shared grid and 0.82 with 2000 steps). FD-AROC and MinDist are
  computed per frame (:mod:`lbds.tools.fdaroc`, points sorted by FPR, closed by ``(0, 0)`` and
  ``(1, TPR_max)``) and averaged over the frames; the ROC plotted is the mean (FPR, TPR) over
  the frames at each threshold.
* **Matching radius.** The circle's diameter is the frame's blur extent (§3.4.1), at least
  3 px, and (``cap_radius=True``, the default) at most the median spacing of the frame's
  ground-truth corners (:func:`lbds.tools.fdaroc.corner_spacing`): ``radius = max(1.5,
  min(blur_px / 2, spacing / 2))``. Without the cap the pebble scene's Shi-Tomasi ground truth
  (about 3900 corners, 10 px apart) is matched by any detection once the blur passes 20 px and
  its No-DB FD-AROC *rises* with blur (0.61 at Sp02, 0.97 at Sp05); the checkerboard (80 px
  squares) is capped only from 80 px of blur on.
* **Quality.** PSNR, SSIM and NCC (:mod:`lbds.tools.quality`) against the sharp reference where
  the split has one, else absent; ``seconds_per_frame`` is the deblurring time alone (partner
  registration included, reading and detectors excluded).
* **Cache.** Each unit's result is stored as ``<out>/.cache/<key>.json``; the key hashes the
  split file's path, size and modification time (and the partner split's), the sequence, the
  frame indices, the method and its parameters, the detectors, the thresholds and the lbds
  version, so a rerun computes only the units whose inputs changed.
* **Scheduler.** ``None``: a ``dask.distributed.LocalCluster`` of processes with one thread each
  (``workers`` of them, default the number of cores); ``"tcp://host:port"``: an existing Dask
  scheduler; ``"synchronous"``: every unit in this process, one after the other (debugging).
"""

from __future__ import annotations

import base64
import dataclasses
import hashlib
import json
import logging
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from lbds.dataset.psf import rotations_from_rates
from lbds.dataset.split import Frame, Split, open_split
from lbds.dataset.validate import validate_split
from lbds.schemas import lbds_version
from lbds.schemas.errors import ConfigError, SplitError
from lbds.schemas.outputs import create_folder, write_text
from lbds.tools import deblur, fdaroc, quality

__all__ = [
    "DEFAULT_PARAMS",
    "METHODS",
    "RAIL_SPLITS",
    "BenchRun",
    "Unit",
    "detector_thresholds",
    "partner_split_name",
    "plan_units",
    "run_bench",
    "run_unit",
]

log = logging.getLogger(__name__)

#: The methods and their default parameters (keyword arguments of :mod:`lbds.tools.deblur`).
DEFAULT_PARAMS: dict[str, dict[str, Any]] = {
    "none": {},
    "wiener": {"nsr": 0.01},
    "rl": {"iterations": 30},
    "krishnan": {"lam": 2000.0, "alpha": 2.0 / 3.0},
    "mid": {"mode": "rl", "iterations": 30, "nsr": 0.003},
}
METHODS: tuple[str, ...] = tuple(DEFAULT_PARAMS)
#: Display names, as the thesis's tables spell them.
METHOD_LABELS: dict[str, str] = {
    "none": "No-DB",
    "wiener": "Wiener",
    "rl": "R-L",
    "krishnan": "Krishnan",
    "mid": "MID",
}
#: The rail splits in order of speed; ``mid`` pairs each with the next (the last with the previous).
RAIL_SPLITS: tuple[str, ...] = ("Sp02", "Sp03", "Sp05", "Sp06", "Sp07", "Sp09", "Sp11", "Sp13")
#: Threshold range (largest, smallest) of each detector's responses on [0, 1] images.
THRESHOLD_RANGES: dict[str, tuple[float, float]] = {
    "harris": (1e-1, 1e-12),
    "shi-tomasi": (1.0, 1e-8),
    "fast": (254.0, 1.0),
    "orb": (1e-1, 1e-10),
    "sift": (1.0, 1e-5),
}
#: Bumped when a unit's result changes meaning, so old cache entries are not reused.
CACHE_FORMAT = 2
THUMBNAIL_WIDTH = 320
SYNCHRONOUS = "synchronous"
THRESHOLD_MODES = ("fixed", "sweep")

Progress = Callable[[int, int], None]


# --------------------------------------------------------------------------------------------
# options
# --------------------------------------------------------------------------------------------


def check_methods(methods: Sequence[str]) -> tuple[str, ...]:
    """The methods, checked and without duplicates.

    Raises:
        ConfigError: an unknown name or an empty list.
    """
    out = tuple(dict.fromkeys(m.strip() for m in methods if m.strip()))
    if not out:
        raise ConfigError(f"--methods is empty; choose from {', '.join(METHODS)}")
    for name in out:
        if name not in DEFAULT_PARAMS:
            raise ConfigError(f"unknown method {name!r}; choose from {', '.join(METHODS)}")
    return out


def check_detectors(detectors: Sequence[str]) -> tuple[str, ...]:
    """The detectors, checked and without duplicates.

    Raises:
        ConfigError: an unknown name or an empty list.
    """
    out = tuple(dict.fromkeys(d.strip() for d in detectors if d.strip()))
    if not out:
        raise ConfigError(f"--detectors is empty; choose from {', '.join(fdaroc.DETECTORS)}")
    for name in out:
        if name not in fdaroc.DETECTORS:
            raise ConfigError(
                f"unknown detector {name!r}; choose from {', '.join(fdaroc.DETECTORS)}"
            )
    return out


def method_params(
    methods: Sequence[str], overrides: Mapping[str, Mapping[str, Any]] | None
) -> dict[str, dict[str, Any]]:
    """Each method's parameters: the defaults updated with ``overrides``.

    Raises:
        ConfigError: an override for a method not run, or a parameter the method does not take.
    """
    out = {m: dict(DEFAULT_PARAMS[m]) for m in methods}
    for method, values in (overrides or {}).items():
        if method not in out:
            raise ConfigError(
                f"--param {method}.…: {method!r} is not among the methods run ({', '.join(out)})"
            )
        for key, value in values.items():
            if key not in DEFAULT_PARAMS[method]:
                known = ", ".join(DEFAULT_PARAMS[method]) or "none"
                raise ConfigError(
                    f"--param {method}.{key}: {method} has no parameter {key!r} (it takes {known})"
                )
            out[method][key] = check_param(method, key, value)
    return out


#: The type and range of every method parameter: (int|float, lowest, highest) or the choices.
#: The bounds keep the work bounded (iterations) and the filters defined (nsr, lam > 0).
PARAM_RANGES: dict[tuple[str, str], tuple[type, float, float] | tuple[str, ...]] = {
    ("wiener", "nsr"): (float, 1e-8, 10.0),
    ("rl", "iterations"): (int, 1, 1000),
    ("krishnan", "lam"): (float, 1e-3, 1e7),
    ("krishnan", "alpha"): (float, 0.1, 2.0),
    ("mid", "mode"): ("rl", "select", "regularised"),
    ("mid", "iterations"): (int, 1, 1000),
    ("mid", "nsr"): (float, 1e-8, 10.0),
}


def check_param(method: str, key: str, value: Any) -> Any:
    """A method parameter of the right type and within :data:`PARAM_RANGES`.

    Raises:
        ConfigError: naming the parameter, the value and what it must be.
    """
    spec = PARAM_RANGES[(method, key)]
    name = f"--param {method}.{key}={value!r}"
    if isinstance(spec[0], str):
        if value not in spec:
            raise ConfigError(f"{name}: choose one of {', '.join(map(str, spec))}")
        return value
    kind, low, high = spec
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{name}: give a number ({kind.__name__}) from {low:g} to {high:g}")
    if kind is int and not float(value).is_integer():
        raise ConfigError(f"{name}: give a whole number from {low:g} to {high:g}")
    if not (math.isfinite(value) and low <= value <= high):
        raise ConfigError(f"{name}: give a value from {low:g} to {high:g}")
    return kind(value)


def parse_param(text: str) -> tuple[str, str, Any]:
    """``"wiener.nsr=0.005"`` → ``("wiener", "nsr", 0.005)``; the value is JSON or a string.

    Raises:
        ConfigError: not of the form METHOD.KEY=VALUE.
    """
    head, sep, raw = text.partition("=")
    method, dot, key = head.strip().partition(".")
    if not sep or not dot or not method or not key:
        raise ConfigError(f"--param {text!r}: write METHOD.KEY=VALUE, e.g. wiener.nsr=0.005")
    try:
        value: Any = json.loads(raw)
    except ValueError:  # a bare word such as ``select``
        value = raw.strip()
    return method, key.strip(), value


def detector_thresholds(detector: str, n: int = 100) -> npt.NDArray[np.float64]:
    """The fixed thresholds of a detector, shared by every method, frame and split.

    ``n - 1`` thresholds spaced geometrically from the largest to the smallest value of
    :data:`THRESHOLD_RANGES`, then ``-inf`` (every candidate detected). FAST: every integer
    score 254, 253, ..., 1, then ``-inf``, whatever ``n`` (its scores are integers, so these are
    all its operating points).

    Returns:
        ``(T,)`` decreasing thresholds.
    """
    if n < 2:
        raise ConfigError(f"--thresholds {n}: need at least 2")
    hi, lo = THRESHOLD_RANGES[detector]
    values = np.geomspace(hi, lo, n - 1)
    if detector == "fast":
        values = np.arange(254.0, 0.0, -1.0)  # every integer score: all its operating points
    return np.append(values, -np.inf)


# --------------------------------------------------------------------------------------------
# work units
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Unit:
    """One work unit: a batch of frames of one sequence, deblurred by one method.

    Attributes:
        split: the split's label in the report (the file's stem).
        path: the split file.
        sequence: the sequence's name.
        frames: indices of the frames in the sequence.
        method: a name of :data:`METHODS`.
        params: the method's parameters, as sorted (key, value) pairs.
        detectors: the detectors to evaluate.
        n_thresholds: thresholds per detector.
        thresholds: ``"sweep"`` (per frame and method, :func:`lbds.tools.fdaroc.sweep_thresholds`)
            or ``"fixed"`` (:func:`detector_thresholds`, shared by every frame and method).
        partner_path: ``mid`` on rail frames: the partner split file.
        cap_radius: cap the matching radius at half the corner spacing (module docstring).
        sample: whether to return thumbnails of the first frame.
        key: the cache key.
    """

    split: str
    path: str
    sequence: str
    frames: tuple[int, ...]
    method: str
    params: tuple[tuple[str, Any], ...]
    detectors: tuple[str, ...]
    n_thresholds: int
    thresholds: str
    partner_path: str | None
    sample: bool
    cap_radius: bool = True
    key: str = ""


def partner_split_name(name: str) -> str:
    """The split ``mid`` pairs rail split ``name`` with (:data:`RAIL_SPLITS`).

    Raises:
        ConfigError: ``name`` is not a rail split.
    """
    if name not in RAIL_SPLITS:
        raise ConfigError(
            f"{name}: mid pairs rail frames across the speed splits {', '.join(RAIL_SPLITS)}; "
            f"name the split file after its speed split (e.g. Sp05.h5) or drop mid"
        )
    i = RAIL_SPLITS.index(name)
    return RAIL_SPLITS[i + 1] if i + 1 < len(RAIL_SPLITS) else RAIL_SPLITS[i - 1]


def _file_identity(path: Path) -> dict[str, Any]:
    st = path.stat()
    return {"path": str(path.resolve()), "size": st.st_size, "mtime_ns": st.st_mtime_ns}


def _unit_key(unit: Unit, identities: Mapping[str, dict[str, Any]]) -> str:
    document = {
        "cache_format": CACHE_FORMAT,
        "lbds": lbds_version(),
        "split": identities[unit.path],
        "partner": identities[unit.partner_path] if unit.partner_path else None,
        "sequence": unit.sequence,
        "frames": list(unit.frames),
        "method": unit.method,
        "params": [list(p) for p in unit.params],
        "detectors": list(unit.detectors),
        "n_thresholds": unit.n_thresholds,
        "thresholds": unit.thresholds,
        "cap_radius": unit.cap_radius,
        "sample": unit.sample,
    }
    text = json.dumps(document, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:32]


def _select_frames(n: int, limit: int | None) -> list[int]:
    if limit is None or limit >= n:
        return list(range(n))
    if limit < 1:
        raise ConfigError(f"--frames {limit}: need at least 1")
    return sorted(set(np.linspace(0, n - 1, limit).round().astype(int).tolist()))


def _trigger_indices(split: Split, sequence: str) -> npt.NDArray[np.int64]:
    seq = split.sequences[sequence]
    frames = seq.group["frames"]
    if "trigger_index" not in frames:
        return np.full(len(seq), -1, dtype=np.int64)
    return np.asarray(frames["trigger_index"][()], dtype=np.int64)


def _partner_sequence(split: Split, partner: Split, sequence: str) -> str:
    """The partner split's sequence of the same scene, in the same position among that scene's."""
    scene = split.sequences[sequence].attrs.get("scene")
    mine = [n for n, s in split.sequences.items() if s.attrs.get("scene") == scene]
    theirs = [n for n, s in partner.sequences.items() if s.attrs.get("scene") == scene]
    position = mine.index(sequence)
    if position >= len(theirs):
        raise SplitError(
            f"{partner.path}: no sequence of scene {scene!r} to pair with {split.path.name} "
            f"sequence {sequence} (mid needs the same scenes in both speed splits)"
        )
    return theirs[position]


def plan_units(
    paths: Sequence[Path],
    *,
    methods: Sequence[str],
    detectors: Sequence[str],
    params: Mapping[str, Mapping[str, Any]],
    frames: int | None = None,
    batch: int = 4,
    n_thresholds: int = 100,
    thresholds: str = "fixed",
    cap_radius: bool = True,
) -> tuple[list[Unit], dict[str, dict[str, Any]]]:
    """Open the splits, resolve the multi-image partners, and cut the work into units.

    Args:
        paths: the split files.
        methods, detectors: checked names.
        params: every method's parameters (:func:`method_params`).
        frames: at most this many frames per sequence, evenly spaced; None = all.
        batch: frames per unit.
        n_thresholds: thresholds per detector.
        thresholds: ``"fixed"`` or ``"sweep"`` (:class:`Unit`).
        cap_radius: cap the matching radius at half the corner spacing.

    Returns:
        The units, and per split label its information (path, sequences, frames, blur).

    Raises:
        SplitError: a missing or broken split, or a missing partner split or frame.
        ConfigError: bad options.
    """
    if batch < 1:
        raise ConfigError(f"--batch {batch}: need at least 1")
    detector_thresholds(detectors[0], n_thresholds)  # checks n_thresholds
    if thresholds not in THRESHOLD_MODES:
        raise ConfigError(f"--thresholds {thresholds}: choose {' or '.join(THRESHOLD_MODES)}")
    units: list[Unit] = []
    info: dict[str, dict[str, Any]] = {}
    identities: dict[str, dict[str, Any]] = {}
    seen: dict[Path, str] = {}
    for raw in paths:
        path = Path(raw)
        split = checked_split(path)
        resolved = path.resolve()
        if resolved in seen:
            continue
        label = path.stem
        if label in info:
            raise ConfigError(
                f"{path}: two splits named {label} ({info[label]['path']} and {path}); "
                f"bench each folder on its own"
            )
        seen[resolved] = label
        identities[str(path)] = _file_identity(path)
        partner: Split | None = None
        sequences: dict[str, Any] = {}
        for seq_name, seq in split.sequences.items():
            chosen = _select_frames(len(seq), frames)
            triggers = _trigger_indices(split, seq_name)
            sequences[seq_name] = {
                "frames": chosen,
                "has_sharp": seq.has_sharp,
                "blur_px": [float(seq.dataset("frames/blur_px")[i]) for i in chosen],
                "rail": bool(np.all(triggers[chosen] >= 0)),
            }
            if "mid" in methods and np.any(triggers[chosen] >= 0):
                if partner is None:
                    partner = _open_partner(path)
                    identities[str(partner.path)] = _file_identity(partner.path)
                _check_partner_frames(split, partner, seq_name, triggers, chosen)
            for b in range(0, len(chosen), batch):
                for method in methods:
                    rail_mid = method == "mid" and bool(np.any(triggers[chosen] >= 0))
                    unit = Unit(
                        split=label,
                        path=str(path),
                        sequence=seq_name,
                        frames=tuple(chosen[b : b + batch]),
                        method=method,
                        params=tuple(sorted(params[method].items())),
                        detectors=tuple(detectors),
                        n_thresholds=n_thresholds,
                        thresholds=thresholds,
                        cap_radius=cap_radius,
                        partner_path=str(partner.path) if rail_mid and partner else None,
                        sample=b == 0 and len(sequences) == 1,  # the split's first frames
                    )
                    units.append(unit)
        info[label] = {
            "path": str(path),
            "name": split.attrs.get("split", label),
            "source": split.attrs.get("source", ""),
            "sequences": sequences,
        }
    keyed = [dataclasses.replace(u, key=_unit_key(u, identities)) for u in units]
    return keyed, info


def _open_partner(path: Path) -> Split:
    partner_name = partner_split_name(path.stem)
    partner_path = path.with_name(partner_name + path.suffix)
    if not partner_path.is_file():
        raise SplitError(
            f"{partner_path}: missing; mid pairs {path.name} with the {partner_name} split "
            f"beside it (build it with lbds build-benchmark) or drop mid from --methods"
        )
    return checked_split(partner_path)


def checked_split(path: Path) -> Split:
    """Open a split that passes ``lbds validate``; the bench refuses one that does not.

    A corrupted ``corners/offsets`` or a kernel that does not sum to 1 would silently change
    FD-AROC, so every split (and multi-image partner) is validated before any work is planned.

    Raises:
        SplitError: naming the split, the number of problems and the first of them.
    """
    problems = validate_split(path)
    if problems:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise SplitError(
            f"{path}: fails `lbds validate`: {problems[0]}{more}; re-export it or fix the file"
        )
    return open_split(path)


def _check_partner_frames(
    split: Split,
    partner: Split,
    sequence: str,
    triggers: npt.NDArray[np.int64],
    chosen: Sequence[int],
) -> None:
    other = _partner_sequence(split, partner, sequence)
    available = set(_trigger_indices(partner, other).tolist())
    for i in chosen:
        k = int(triggers[i])
        if k >= 0 and k not in available:
            raise SplitError(
                f"{partner.path}: sequence {other} has no frame at trigger_index {k}, the "
                f"partner of {split.path.name} {sequence} frame {i}; rebuild the pair of "
                f"splits from the same rail run or drop mid"
            )


# --------------------------------------------------------------------------------------------
# running one unit (in a worker)
# --------------------------------------------------------------------------------------------


def _as_unit_float(image: npt.NDArray[Any]) -> npt.NDArray[np.float32]:
    return np.asarray(image, dtype=np.float32) / np.float32(255.0)


def _deblur_single(
    method: str, frame: Frame, params: Mapping[str, Any]
) -> npt.NDArray[np.floating[Any]]:
    image = _as_unit_float(frame.blurred)
    if method == "none":
        return image
    name = {"wiener": "wiener", "rl": "richardson_lucy", "krishnan": "krishnan_fergus"}[method]
    psf = np.asarray(frame.psf)
    if psf.shape[:2] == (1, 1):
        fn: Callable[..., npt.NDArray[np.floating[Any]]] = getattr(deblur, name)
        return fn(image, psf[0, 0], **params)
    return deblur.spatially_varying(name, image, psf, frame.psf_centers, **params)


def _rail_shift(frame: Frame, other: Frame) -> tuple[float, float]:
    """Translation (dx, dy) taking ``frame``'s coordinates to ``other``'s, from the corners.

    Zero unless both frames have corners and every corner of ``frame`` has a nearest partner
    corner well inside half the corner spacing (so the shift is unambiguous).
    """
    a = np.asarray(frame.corners, dtype=np.float64).reshape(-1, 2)
    b = np.asarray(other.corners, dtype=np.float64).reshape(-1, 2)
    if len(a) < 2 or len(b) < 2:
        return 0.0, 0.0
    spacing = float(np.median(cKDTree(a).query(a, k=2)[0][:, 1]))
    dist, idx = cKDTree(b).query(a)
    if not np.all(dist < 0.25 * spacing):
        return 0.0, 0.0
    d = np.median(b[idx] - a, axis=0)
    return float(d[0]), float(d[1])


def _gyro(seq: Any, split: Split) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Gyro samples ``t`` (T,) and rates in camera axes (T, 3), from the first stream with one.

    A stream qualifies with a (T, 3) field whose name contains ``angular_velocity`` or
    ``rate``; its rotation to camera axes is ``calibration/R_camera_<stream>`` (mocap: body).
    """
    for stream in ("imu", "fog", *seq.streams):
        if stream not in seq.streams:
            continue
        group = seq.group["motion"][stream]
        for name, ds in group.items():
            if name == "t" or ds.ndim != 2 or ds.shape[1] != 3:
                continue
            if "angular_velocity" in name or "rate" in name:
                rot_name = "R_camera_body" if stream == "mocap" else f"R_camera_{stream}"
                rot = split.calibration.get(rot_name, np.eye(3))
                return np.asarray(group["t"][()]), np.asarray(ds[()], np.float64) @ rot.T
    return np.zeros(0), np.zeros((0, 3))


def _register_by_rotation(
    image: npt.NDArray[np.floating[Any]],
    frame: Frame,
    other: Frame,
    gyro: tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]],
    camera_matrix: npt.NDArray[np.float64],
) -> npt.NDArray[np.floating[Any]]:
    """``image`` (taken as ``other``) warped into ``frame``'s view by ``K Rᵀ K⁻¹``."""
    t, w = gyro
    t_ref = float(np.mean(frame.t_exposure))
    t_eval = float(np.mean(other.t_exposure))
    if len(t) < 2 or min(t_ref, t_eval) < t[0] or max(t_ref, t_eval) > t[-1]:
        log.warning(
            "%s frame %d: no gyro rates around both exposures; mid uses frame %d unregistered",
            frame.sequence,
            frame.index,
            other.index,
        )
        return image
    keep = np.concatenate([[True], np.diff(t) > 0])
    rot = rotations_from_rates(t[keep], w[keep], t_ref, [t_eval])[0]
    k = np.asarray(camera_matrix, dtype=np.float64)
    h = k @ rot.T @ np.linalg.inv(k)  # pixel of frame -> pixel of other
    height, width = image.shape[:2]
    warped: npt.NDArray[np.floating[Any]] = cv2.warpPerspective(  # type: ignore[assignment]
        image,
        h,
        (width, height),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_REFLECT,
    )
    return warped


def _deblur_mid(
    unit: Unit, split: Split, frame: Frame, params: Mapping[str, Any]
) -> npt.NDArray[np.floating[Any]]:
    image = _as_unit_float(frame.blurred)
    seq = split.sequences[frame.sequence]
    if frame.trigger_index >= 0:
        if unit.partner_path is None:
            raise SplitError(f"{split.path}: frame {frame.index} is a rail frame without partner")
        partner = open_split(unit.partner_path)
        other_seq = partner.sequences[_partner_sequence(split, partner, frame.sequence)]
        triggers = _trigger_indices(partner, other_seq.name)
        other = other_seq[int(np.flatnonzero(triggers == frame.trigger_index)[0])]
        second = _as_unit_float(other.blurred)
        dx, dy = _rail_shift(frame, other)
        if abs(dx) > 0.01 or abs(dy) > 0.01:
            m = np.array([[1.0, 0.0, dx], [0.0, 1.0, dy]])
            height, width = image.shape[:2]
            second = cv2.warpAffine(  # type: ignore[assignment]
                second,
                m,
                (width, height),
                flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                borderMode=cv2.BORDER_REFLECT,
            )
    else:
        j = frame.index + 1 if frame.index + 1 < len(seq) else frame.index - 1
        if j < 0:  # a one-frame sequence: the method on that frame alone
            return _multi_image([image], [np.asarray(frame.psf)], frame, params)
        other = seq[j]
        second = _register_by_rotation(
            _as_unit_float(other.blurred),
            frame,
            other,
            _gyro(seq, split),
            split.calibration["camera_matrix"],
        )
    psf_a, psf_b = np.asarray(frame.psf), np.asarray(other.psf)
    if psf_a.shape[:2] != psf_b.shape[:2]:
        raise SplitError(
            f"{split.path}: {frame.sequence} frame {frame.index} has a {psf_a.shape[:2]} PSF grid, "
            f"its mid partner {psf_b.shape[:2]}; mid needs the same grid in both"
        )
    return _multi_image([image, second], [psf_a, psf_b], frame, params)


def _multi_image(
    images: Sequence[npt.NDArray[np.floating[Any]]],
    psf_grids: Sequence[npt.NDArray[Any]],
    frame: Frame,
    params: Mapping[str, Any],
) -> npt.NDArray[np.floating[Any]]:
    """Multi-image deblurring of registered frames with their PSF grids (Gy, Gx, kh, kw)."""
    if psf_grids[0].shape[:2] == (1, 1):
        return deblur.multi_image(images, [g[0, 0] for g in psf_grids], **params)
    return deblur.spatially_varying_multi(images, psf_grids, frame.psf_centers, **params)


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
    return value if math.isfinite(value) else None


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


def _score_detectors(
    unit: Unit,
    restored: npt.NDArray[np.float32],
    corners: npt.NDArray[np.float64],
    blur_px: float,
    fixed: Mapping[str, npt.NDArray[np.float64]],
) -> dict[str, Any]:
    scores: dict[str, Any] = {}
    cap = 0.5 * fdaroc.corner_spacing(corners) if unit.cap_radius and len(corners) else math.inf
    for detector in unit.detectors:
        if len(corners) == 0:
            scores[detector] = None
            continue
        curve = fdaroc.roc_curve(
            restored,
            corners,
            blur_px=blur_px,
            max_radius=cap if math.isfinite(cap) else None,
            detector=detector,
            n_thresholds=unit.n_thresholds,
            thresholds=fixed[detector] if unit.thresholds == "fixed" else None,
        )
        scores[detector] = {
            "fd_aroc": curve.fd_aroc,
            "min_dist": curve.min_dist,
            "fpr": curve.fpr.round(6).tolist(),
            "tpr": curve.tpr.round(6).tolist(),
        }
    return scores


def run_units(units: Sequence[Unit]) -> list[dict[str, Any]]:
    """:func:`run_unit` for units of one split, sequence and frames (:func:`group_units`).

    Each frame (its sharp reference, corners and the reference's SSIM statistics) is read and
    prepared once and then restored by every unit's method, so a group costs one read per frame
    instead of one per method. The results are the same as running the units one by one.

    Returns:
        One result per unit, in order.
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
    fixed = {d: detector_thresholds(d, u.n_thresholds) for u in units for d in u.detectors}
    rows: list[list[dict[str, Any]]] = [[] for _ in units]
    samples: list[dict[str, str | None] | None] = [None for _ in units]
    for index in first.frames:
        frame = seq[index]
        corners = np.asarray(frame.corners, dtype=np.float64).reshape(-1, 2)
        reference = quality.SsimReference(frame.sharp) if frame.sharp is not None else None
        for u, unit in enumerate(units):
            params = dict(unit.params)
            start = time.perf_counter()
            if unit.method == "mid":
                restored = _deblur_mid(unit, split, frame, params)
            else:
                restored = _deblur_single(unit.method, frame, params)
            seconds = time.perf_counter() - start
            restored = np.clip(restored, 0.0, 1.0).astype(np.float32, copy=False)
            row: dict[str, Any] = {"index": index, "blur_px": frame.blur_px, "seconds": seconds}
            if frame.sharp is not None and reference is not None:
                row["psnr"] = _finite(quality.psnr(frame.sharp, restored))
                row["ssim"] = reference.score(restored)
                row["ncc"] = quality.ncc(frame.sharp, restored)
            row["detectors"] = _score_detectors(unit, restored, corners, frame.blur_px, fixed)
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


# --------------------------------------------------------------------------------------------
# scheduling and caching
# --------------------------------------------------------------------------------------------


def _worker_setup() -> None:
    """One thread per worker: OpenCV and the FFTs of :mod:`lbds.tools.deblur`."""
    cv2.setNumThreads(1)
    if hasattr(deblur, "_NTHREADS"):
        deblur._NTHREADS = 1  # one process per core: no FFT threads
    if hasattr(deblur, "_WORKERS"):
        deblur._WORKERS = 1


def _cache_path(cache: Path, key: str) -> Path:
    return cache / f"{key}.json"


def _load_cached(cache: Path, unit: Unit) -> dict[str, Any] | None:
    path = _cache_path(cache, unit.key)
    if not path.is_file():
        return None
    try:
        result: dict[str, Any] = json.loads(path.read_text())
    except (OSError, ValueError):
        log.warning("%s: unreadable cache entry, recomputing", path)
        return None
    return result if result.get("key") == unit.key else None


def _store(cache: Path, result: dict[str, Any]) -> None:
    write_text(_cache_path(cache, result["key"]), json.dumps(result), option="cache")


def _execute(
    todo: Sequence[Unit],
    *,
    scheduler: str | None,
    workers: int | None,
    on_result: Callable[[dict[str, Any]], None],
) -> dict[str, Any]:
    """Run the units; returns the scheduler's description for the run info."""
    if not todo:
        return {"scheduler": scheduler or "local", "workers": 0}
    groups = group_units(todo)
    if scheduler == SYNCHRONOUS:
        for group in groups:
            for result in run_units(group):
                on_result(result)
        return {"scheduler": SYNCHRONOUS, "workers": 1}
    from dask.distributed import Client, LocalCluster, as_completed

    if not log.isEnabledFor(logging.INFO):  # Dask logs every worker's start at INFO
        logging.getLogger("distributed").setLevel(logging.WARNING)
    cluster: LocalCluster | None = None
    if scheduler is None:
        n = workers or os.cpu_count() or 1
        cluster = LocalCluster(
            n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None
        )
        client = Client(cluster)
        described = {"scheduler": "local", "workers": n}
    else:
        try:
            client = Client(scheduler, timeout=10)
        except (OSError, TimeoutError, ValueError) as err:
            raise ConfigError(
                f"--scheduler {scheduler}: cannot connect ({err}); start `dask scheduler` and "
                f"workers there, or leave --scheduler out for a local cluster"
            ) from err
        described = {"scheduler": scheduler, "workers": len(client.scheduler_info()["workers"])}
    try:
        client.run(_worker_setup)
        futures = [
            client.submit(run_units, g, key=f"lbds-units-{g[0].key}", pure=False) for g in groups
        ]
        for future in as_completed(futures):
            for result in future.result():
                on_result(result)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return described


@dataclass
class BenchRun:
    """What :func:`run_bench` did.

    Attributes:
        results: the ``results.json`` document.
        units: work units in all.
        computed: units computed (the rest came from the cache).
        seconds: wall time of the run.
        files: the report files written.
    """

    results: dict[str, Any]
    units: int
    computed: int
    seconds: float
    files: list[Path] = field(default_factory=list)


def run_bench(
    splits: Sequence[str | os.PathLike[str]],
    *,
    methods: Sequence[str],
    detectors: Sequence[str],
    out: str | os.PathLike[str],
    params: Mapping[str, Mapping[str, Any]] | None = None,
    scheduler: str | None = None,
    workers: int | None = None,
    frames: int | None = None,
    batch: int = 4,
    n_thresholds: int = 100,
    thresholds: str = "fixed",
    cap_radius: bool = True,
    progress: Progress | None = None,
) -> BenchRun:
    """Run the benchmark and write the report (:mod:`lbds.tools.report`) into ``out``.

    Args:
        splits: split files (``.h5``).
        methods: names of :data:`METHODS`.
        detectors: names of :data:`lbds.tools.fdaroc.DETECTORS`.
        out: the report folder (created; ``out/.cache`` holds the unit results).
        params: per method, parameters overriding :data:`DEFAULT_PARAMS`.
        scheduler: None (local cluster), ``"tcp://…"`` or ``"synchronous"``.
        workers: local cluster size; default the number of cores.
        frames: at most this many frames per sequence, evenly spaced; None = all.
        batch: frames per work unit.
        n_thresholds: thresholds per detector.
        thresholds: ``"fixed"`` (shared by every method, frame and split; the default) or
            ``"sweep"`` (per frame and method), see the module docstring.
        cap_radius: cap the matching radius at half the ground-truth corner spacing (module
            docstring); False = the blur alone sets it.
        progress: called as ``progress(done, total)`` as units finish (cached ones first).

    Raises:
        ConfigError: a bad option. SplitError: a missing or broken split or partner.
    """
    from lbds.tools import report

    start = time.perf_counter()
    if not splits:
        raise ConfigError("no split given; name one or more split files (.h5)")
    chosen_methods = check_methods(methods)
    chosen_detectors = check_detectors(detectors)
    all_params = method_params(chosen_methods, params)
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers {workers}: need at least 1")
    units, info = plan_units(
        [Path(p) for p in splits],
        methods=chosen_methods,
        detectors=chosen_detectors,
        params=all_params,
        frames=frames,
        batch=batch,
        n_thresholds=n_thresholds,
        thresholds=thresholds,
        cap_radius=cap_radius,
    )
    out_dir = Path(out)
    cache = create_folder(out_dir / ".cache")
    results: dict[str, dict[str, Any]] = {}
    todo: list[Unit] = []
    for unit in units:
        cached = _load_cached(cache, unit)
        if cached is None:
            todo.append(unit)
        else:
            results[unit.key] = cached
    total = len(units)
    if progress is not None:
        progress(len(results), total)

    def on_result(result: dict[str, Any]) -> None:
        _store(cache, result)
        results[result["key"]] = result
        if progress is not None:
            progress(len(results), total)

    log.info("bench: %d units, %d cached, %d to compute", total, total - len(todo), len(todo))
    described = _execute(todo, scheduler=scheduler, workers=workers, on_result=on_result)
    seconds = time.perf_counter() - start
    run_info = {
        "lbds_version": lbds_version(),
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "splits": [str(p) for p in splits],
        "methods": list(chosen_methods),
        "method_labels": {m: METHOD_LABELS[m] for m in chosen_methods},
        "params": all_params,
        "detectors": list(chosen_detectors),
        "n_thresholds": n_thresholds,
        "threshold_mode": thresholds,
        "matching_radius": (
            "max(1.5, min(blur_px / 2, corner_spacing / 2))"
            if cap_radius
            else "max(1.5, blur_px / 2)"
        ),
        "thresholds": (
            {
                d: [t if math.isfinite(t) else None for t in detector_thresholds(d, n_thresholds)]
                for d in chosen_detectors
            }
            if thresholds == "fixed"
            else None
        ),
        "frames_per_sequence": frames,
        "batch": batch,
        "units": total,
        "units_computed": len(todo),
        "units_cached": total - len(todo),
        "seconds": round(seconds, 3),
        **described,
    }
    document = report.build_results([results[u.key] for u in units], info, run_info)
    files = report.write_report(document, [results[u.key] for u in units], out_dir)
    return BenchRun(document, total, len(todo), time.perf_counter() - start, files)
