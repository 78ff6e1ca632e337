"""Check a split file against ``schemas/split_layout.json``.

:func:`validate_split` walks the file and the layout side by side: missing and unexpected groups
and datasets, dtypes, shapes (every dimension consistent across a sequence's datasets), chunking,
filters, attributes, and the value constraints the layout names (kernels ≥ 0 summing to 1,
corner offsets, exposure windows, rotations). Kernels are read one chunk (frame) at a time, so a
large split is checked without holding it in memory. Every finding is a :class:`Problem`, one line
naming the dataset and what to do; a file that is not HDF5 at all gives exactly one.
"""

import logging
import os
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from numpy.typing import NDArray

from lbds.dataset.split import LAYOUT_PATH, attr_value, calibration_record, split_layout
from lbds.schemas.camera import Camera
from lbds.schemas.errors import RecordingError

log = logging.getLogger(__name__)

_FILTER_NAMES = {
    h5py.h5z.FILTER_DEFLATE: "gzip",
    h5py.h5z.FILTER_SHUFFLE: "shuffle",
    h5py.h5z.FILTER_FLETCHER32: "fletcher32",
    h5py.h5z.FILTER_SZIP: "szip",
    h5py.h5z.FILTER_NBIT: "nbit",
    h5py.h5z.FILTER_SCALEOFFSET: "scaleoffset",
    32000: "lzf",
    32001: "blosc",
    32004: "lz4",
    32008: "bitshuffle",
    32015: "zstd",
}
_REWRITE = "rewrite the split with lbds.dataset.split_writer.SplitWriter"


@dataclass(frozen=True)
class Problem:
    """One finding: the HDF5 path at fault (or the file) and what is wrong and what to do."""

    path: str
    message: str

    def __str__(self) -> str:
        return f"{self.path}: {self.message}"


@dataclass
class _Dim:
    value: int
    source: str


class _Walker:
    def __init__(self, h5: h5py.File) -> None:
        self.h5 = h5
        self.problems: list[Problem] = []
        self.good: set[str] = set()  # datasets whose dtype and shape passed

    def add(self, path: str, message: str) -> None:
        self.problems.append(Problem(path or "/", message))

    # -- nodes ---------------------------------------------------------------------------------

    def group(self, group: h5py.Group, spec: dict[str, Any], dims: dict[str, _Dim]) -> None:
        self.attrs(group, spec.get("attrs", {}))
        members: dict[str, Any] = spec.get("members", {})
        each: dict[str, Any] | None = spec.get("each")
        for name, child in members.items():
            path = f"{group.name.rstrip('/')}/{name}"
            if name not in group:
                if not child.get("optional", False):
                    what = "group" if child["kind"] == "group" else "dataset"
                    self.add(path, f"missing {what}; {_REWRITE}")
                continue
            self.node(group, name, child, dims)
        free = [name for name in group if name not in members]
        if each is None:
            for name in free:
                self.add(
                    f"{group.name.rstrip('/')}/{name}",
                    "unexpected member, not in the split layout; remove it (h5py: del f[path])",
                )
        else:
            pattern = re.compile(each.get("pattern", ".*"))
            for name in free:
                path = f"{group.name.rstrip('/')}/{name}"
                if not pattern.match(name):
                    self.add(path, f"name {name!r} does not match {pattern.pattern}; rename it")
                scoped = dict(dims) if each.get("scope") else dims
                self.node(group, name, each["node"], scoped)
        if len(free) < spec.get("min_members", 0):
            self.add(group.name, f"holds no {each['placeholder'] if each else 'member'}; add one")
        for check in spec.get("checks", []):
            self.check(group, check, dims)

    def node(
        self, parent: h5py.Group, name: str, spec: dict[str, Any], dims: dict[str, _Dim]
    ) -> None:
        path = f"{parent.name.rstrip('/')}/{name}"
        try:
            obj = parent[name]
        except (KeyError, OSError, RuntimeError) as err:
            self.add(path, f"cannot be read ({err}); the file may be damaged, {_REWRITE}")
            return
        if spec["kind"] == "group":
            if not isinstance(obj, h5py.Group):
                self.add(path, f"is a dataset, the layout wants a group; {_REWRITE}")
                return
            self.group(obj, spec, dims)
        else:
            if not isinstance(obj, h5py.Dataset):
                self.add(path, f"is a group, the layout wants a dataset; {_REWRITE}")
                return
            self.dataset(obj, spec, dims)

    def dataset(self, ds: h5py.Dataset, spec: dict[str, Any], dims: dict[str, _Dim]) -> None:
        path = ds.name
        ok = True
        allowed = spec["dtype"]
        if allowed == "numeric":
            if ds.dtype.kind not in "biuf":
                self.add(path, f"dtype {ds.dtype} is not numeric; store numbers")
                ok = False
        elif allowed == "string":
            if h5py.check_string_dtype(ds.dtype) is None:
                self.add(
                    path, f"dtype {ds.dtype} is not a string; store text (h5py.string_dtype())"
                )
                ok = False
        elif ds.dtype.name not in allowed:
            self.add(
                path, f"dtype {ds.dtype} but the layout wants {' or '.join(allowed)}; convert it"
            )
            ok = False
        if not self.shape(ds, spec["shape"], dims):
            ok = False
        self.filters(ds)
        if "chunks" in spec and ok:
            self.chunks(ds, spec["chunks"], dims)
        same = spec.get("same_shape_as")
        if same is not None and ds.parent is not None and same in ds.parent:
            other = ds.parent[same]
            if other.shape != ds.shape:
                self.add(
                    path, f"shape {ds.shape} differs from {other.name} {other.shape}; match them"
                )
                ok = False
        if ok:
            self.good.add(path)

    # -- parts ---------------------------------------------------------------------------------

    def shape(self, ds: h5py.Dataset, alternatives: list[list[Any]], dims: dict[str, _Dim]) -> bool:
        reasons: list[str] = []
        for alt in alternatives:
            trial = dict(dims)
            reason = _match_shape(alt, ds.shape, trial, ds.name)
            if reason is None:
                dims.update(trial)
                return True
            reasons.append(reason)
        wanted = " or ".join("(" + ", ".join(str(e) for e in alt) + ")" for alt in alternatives)
        self.add(ds.name, f"shape {ds.shape} does not fit {wanted}: {reasons[0]}; {_REWRITE}")
        return False

    def chunks(self, ds: h5py.Dataset, spec: list[Any], dims: dict[str, _Dim]) -> None:
        wanted: list[int] = []
        for i, entry in enumerate(spec):
            if entry == "...":
                wanted.extend(ds.shape[i:])
                break
            wanted.append(_resolve(entry, dims))
        if ds.chunks != tuple(wanted):
            self.add(
                ds.name,
                f"chunks {ds.chunks} but the layout wants one chunk per frame {tuple(wanted)}; "
                f"rewrite it with chunks={tuple(wanted)}",
            )

    def filters(self, ds: h5py.Dataset) -> None:
        allowed = split_layout()["filters"]["allowed"]
        plist = ds.id.get_create_plist()
        for i in range(plist.get_nfilters()):
            code = plist.get_filter(i)[0]
            name = _FILTER_NAMES.get(code, f"filter {code}")
            if name not in allowed:
                self.add(
                    ds.name,
                    f"uses the {name} filter, which plain h5py, MATLAB or HDFView may not read; "
                    f"rewrite it with {' and '.join(allowed)} only",
                )

    def attrs(self, obj: h5py.Group, spec: dict[str, Any]) -> None:
        for name, rule in spec.items():
            if name not in obj.attrs:
                if not rule.get("optional"):
                    self.add(obj.name, f"missing attribute {name} ({rule['type']}); set it")
                continue
            value = attr_value(obj.attrs[name])
            kind = rule["type"]
            if not _attr_type_ok(value, kind):
                self.add(
                    obj.name, f"attribute {name} is {type(value).__name__}, want {kind}; fix it"
                )
                continue
            if "const" in rule and value != rule["const"]:
                self.add(obj.name, f"attribute {name} is {value!r}, must be {rule['const']!r}")
            if "enum" in rule and value not in rule["enum"]:
                self.add(obj.name, f"attribute {name} is {value!r}, must be one of {rule['enum']}")
            if "pattern" in rule and not re.match(rule["pattern"], value):
                self.add(obj.name, f"attribute {name} {value!r} does not match {rule['pattern']}")

    # -- value checks --------------------------------------------------------------------------

    def check(self, group: h5py.Group, check: dict[str, Any], dims: dict[str, _Dim]) -> None:
        names = [check[k] for k in ("dataset", "points") if k in check] + check.get("datasets", [])
        paths = [f"{group.name.rstrip('/')}/{n}" for n in names]
        if not all(p in self.good for p in paths):
            return  # missing or malformed: already reported
        func = _CHECKS[check["check"]]
        try:
            func(self, group, check)
        except (OSError, RuntimeError, ValueError) as err:
            self.add(paths[0], f"cannot be read ({err}); the file may be damaged, {_REWRITE}")


def _match_shape(
    spec: list[Any], shape: tuple[int, ...], dims: dict[str, _Dim], source: str
) -> str | None:
    """None if ``shape`` fits ``spec`` (binding new dimensions into ``dims``), else why not."""
    if spec and spec[-1] == "...":
        spec = spec[:-1]
        if len(shape) < len(spec):
            return f"needs at least {len(spec)} dimensions"
    elif len(shape) != len(spec):
        return f"needs {len(spec)} dimensions"
    for entry, size in zip(spec, shape, strict=False):
        if isinstance(entry, int):
            if size != entry:
                return f"a dimension is {size}, must be {entry}"
            continue
        name, _, plus = str(entry).partition("+")
        extra = int(plus) if plus else 0
        if name in dims:
            want = dims[name].value + extra
            if size != want:
                return f"{entry} = {want} (from {dims[name].source}), found {size}"
        else:
            dims[name] = _Dim(size - extra, source)
    return None


def _resolve(entry: Any, dims: dict[str, _Dim]) -> int:
    if isinstance(entry, int):
        return entry
    name, _, plus = str(entry).partition("+")
    return dims[name].value + (int(plus) if plus else 0)


def _attr_type_ok(value: Any, kind: str) -> bool:
    if kind == "str":
        return isinstance(value, str)
    if kind == "int":
        return isinstance(value, int) and not isinstance(value, bool)
    if kind == "float":
        return isinstance(value, int | float) and not isinstance(value, bool)
    raise ValueError(f"{LAYOUT_PATH}: unknown attribute type {kind!r}")


def _check_kernels(w: _Walker, group: h5py.Group, check: dict[str, Any]) -> None:
    ds = group[check["dataset"]]
    low, total, atol = check["min"], check["sum"], check["atol"]
    sequence = ds.name.split("/")[2] if ds.name.startswith("/sequences/") else "?"
    first: str | None = None
    bad_frames = 0
    for i in range(ds.shape[0]):  # one chunk per frame: one read, one decompression
        k: NDArray[np.float32] = ds[i]
        sums = k.sum(axis=(-2, -1), dtype=np.float64)
        bad = ~np.isfinite(sums) | (np.abs(sums - total) > atol) | (k.min(axis=(-2, -1)) < low)
        if bad.any():
            bad_frames += 1
            if first is None:
                gy, gx = (int(v) for v in np.argwhere(bad)[0])
                first = (
                    f"sequence {sequence} frame {i}: kernel ({gy}, {gx}) sums to "
                    f"{sums[gy, gx]:.6g} with minimum {float(k[gy, gx].min()):.3g}"
                )
    if first is not None:
        more = f" (and {bad_frames - 1} more frames)" if bad_frames > 1 else ""
        w.add(
            ds.name,
            f"{first}{more}; every kernel must be ≥ {low:g} and sum to {total:g} within {atol:g}: "
            f"clip and renormalise, then {_REWRITE}",
        )


def _check_offsets(w: _Walker, group: h5py.Group, check: dict[str, Any]) -> None:
    ds = group[check["dataset"]]
    offsets = ds[()]
    m = group[check["points"]].shape[0]
    if offsets[0] != 0 or offsets[-1] != m:
        w.add(ds.name, f"starts at {offsets[0]} and ends at {offsets[-1]}: must be 0 and M = {m}")
    steps = np.diff(offsets)
    if np.any(steps < 0):
        w.add(ds.name, f"decreases after frame {int(np.argmax(steps < 0))}; must never decrease")


def _check_interval(w: _Walker, group: h5py.Group, check: dict[str, Any]) -> None:
    ds = group[check["dataset"]]
    t = ds[()]
    good = np.isfinite(t).all(axis=1) & (t[:, 1] > t[:, 0])
    if not good.all():
        i = int(np.argmin(good))
        w.add(ds.name, f"frame {i}: exposure [{t[i, 0]}, {t[i, 1]}] must be finite and end > start")


def _check_nonnegative(w: _Walker, group: h5py.Group, check: dict[str, Any]) -> None:
    ds = group[check["dataset"]]
    v = ds[()]
    bad = np.isnan(v) if not check.get("allow_nan", False) else np.zeros(v.shape, bool)
    bad |= np.isinf(v) | (v < 0)
    if bad.any():
        i = int(np.argmax(bad))
        w.add(ds.name, f"frame {i}: value {v[i]} must be finite and ≥ 0")


def _check_finite(w: _Walker, group: h5py.Group, check: dict[str, Any]) -> None:
    ds = group[check["dataset"]]
    bad = ~np.isfinite(ds[()])
    if bad.any():
        index = np.unravel_index(int(np.argmax(bad)), bad.shape)
        w.add(
            ds.name,
            f"{int(bad.sum())} value(s) NaN or infinite (first at {tuple(map(int, index))}); "
            f"every value must be finite: {_REWRITE}",
        )


def _check_nondecreasing(w: _Walker, group: h5py.Group, check: dict[str, Any]) -> None:
    ds = group[check["dataset"]]
    t = ds[()]
    steps = np.diff(t)
    if not np.isfinite(t).all() or np.any(steps < 0):
        w.add(ds.name, "sample times must be finite and never decrease; sort the stream by t")


def _check_rotation(w: _Walker, group: h5py.Group, check: dict[str, Any]) -> None:
    for name in check["datasets"]:
        r = group[name][()]
        if not np.allclose(r @ r.T, np.eye(3), atol=check["atol"]) or np.linalg.det(r) < 0:
            w.add(f"{group.name}/{name}", "is not a rotation (R Rᵀ = I, det R = +1); fix it")


def _check_image_size(w: _Walker, group: h5py.Group, check: dict[str, Any]) -> None:
    ds = group[check["dataset"]]
    path = check["calibration"]
    if path not in w.good:
        return
    width, height = (int(v) for v in w.h5[path][()])
    if ds.shape[1:3] != (height, width):
        w.add(ds.name, f"frames are {ds.shape[2]}×{ds.shape[1]} but {path} is {width}×{height}")


def _check_camera(w: _Walker, group: h5py.Group, check: dict[str, Any]) -> None:
    """The camera datasets make a :class:`~lbds.schemas.camera.Camera` (distortion count of the
    lens model, a line delay in [0, 1) s); optional datasets that are malformed are skipped
    (already reported)."""
    names = [*check["datasets"], *check.get("optional", [])]
    present = [n for n in names if n in group and f"{group.name}/{n}" in w.good]
    record = calibration_record(group, present)
    try:
        Camera(
            np.asarray(record["camera_matrix"], dtype=np.float64),
            np.asarray(record["distortion"], dtype=np.float64),
            record.get("lens_model", "radtan"),
            line_delay_s=record.get("line_delay_s", 0.0),
        )
    except RecordingError as err:
        w.add(group.name, f"{err}; {_REWRITE}")


_CHECKS: dict[str, Callable[[_Walker, h5py.Group, dict[str, Any]], None]] = {
    "kernels": _check_kernels,
    "offsets": _check_offsets,
    "interval": _check_interval,
    "nonnegative": _check_nonnegative,
    "nondecreasing": _check_nondecreasing,
    "finite": _check_finite,
    "rotation": _check_rotation,
    "image_size": _check_image_size,
    "camera": _check_camera,
}


def validate_split(path: str | os.PathLike[str]) -> list[Problem]:
    """Every way a split file departs from ``schemas/split_layout.json``.

    Args:
        path: the ``.h5`` file.

    Returns:
        the problems found, in file order; empty when the file follows the layout.
    """
    path = Path(path)
    if not path.is_file():
        return [Problem(str(path), "no such file; give the path of a split (.h5) file")]
    try:
        h5 = h5py.File(path, "r")
    except OSError as err:
        return [
            Problem(
                str(path),
                f"not a readable HDF5 file ({err}); it is truncated or not a split: rebuild it",
            )
        ]
    with h5:
        walker = _Walker(h5)
        try:
            walker.group(h5, split_layout()["root"], {})
        except (OSError, RuntimeError) as err:
            walker.add(str(path), f"reading failed ({err}); the file is damaged: rebuild it")
    log.debug("validated %s: %d problems", path, len(walker.problems))
    return walker.problems
