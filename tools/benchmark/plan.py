"""Planning a benchmark run: the splits checked, multi-image partners found, frames cut into units.

Splits are read only through :mod:`lbds.dataset.split` and validated first
(:func:`checked_split`). The partner rules are the package docstring's ("Multi-image partner").
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from lbds.dataset.split import Frame, Split, open_split
from lbds.dataset.validate import validate_split
from lbds.schemas.errors import ConfigError, SplitError
from lbds.tools.benchmark.cache import file_identity, unit_key
from lbds.tools.benchmark.methods import resolve_methods
from lbds.tools.benchmark.registry import REFERENCE_TRACK, Method
from lbds.tools.metrics.fdaroc import PROTOCOLS, THRESHOLD_MODES, detector_thresholds

__all__ = [
    "RAIL_SPLITS",
    "Unit",
    "checked_split",
    "partner_frame",
    "partner_sequence",
    "partner_split_name",
    "plan_units",
]

log = logging.getLogger(__name__)

#: The rail splits in order of speed; ``mid`` pairs each with the next (the last with the previous).
RAIL_SPLITS: tuple[str, ...] = ("Sp02", "Sp03", "Sp05", "Sp06", "Sp07", "Sp09", "Sp11", "Sp13")


@dataclass(frozen=True)
class Unit:
    """One work unit: a batch of frames of one sequence, deblurred by one method.

    Attributes:
        split: the split's label in the report (the file's stem).
        path: the split file.
        sequence: the sequence's name.
        frames: indices of the frames in the sequence.
        method: the method's name (:mod:`lbds.tools.benchmark.registry`).
        params: the method's parameters, as sorted (key, value) pairs.
        method_spec: the ``--method`` spec a worker loads the method by (None: a built-in or
            entry-point method, found by name).
        method_identity: what identifies the method's code in the cache key: its version and
            origin, and for a file its size and modification time.
        detectors: the detectors to evaluate.
        n_thresholds: thresholds per detector.
        thresholds: ``"sweep"`` (per frame and method, :func:`lbds.tools.metrics.sweep_thresholds`)
            or ``"fixed"`` (:func:`lbds.tools.metrics.detector_thresholds`, shared by every frame
            and method).
        partner_path: ``mid`` on rail frames: the partner split file.
        cap_radius: cap the matching radius at half the corner spacing (package docstring).
        protocol: how true positives are counted, ``"lbds"`` or ``"thesis"``
            (:mod:`lbds.tools.metrics.fdaroc`).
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
    protocol: str = "lbds"
    method_spec: str | None = None
    method_identity: str = ""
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


def _select_frames(n: int, limit: int | None) -> list[int]:
    """At most ``limit`` evenly spaced indices of ``n`` frames (all for None)."""
    if limit is None or limit >= n:
        return list(range(n))
    if limit < 1:
        raise ConfigError(f"--frames {limit}: need at least 1")
    return sorted(set(np.linspace(0, n - 1, limit).round().astype(int).tolist()))


def partner_sequence(split: Split, partner: Split, sequence: str) -> str:
    """The partner split's sequence of the same scene, in the same position among that scene's.

    Raises:
        SplitError: the partner split has no such sequence.
    """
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


def partner_frame(split: Split, partner: Split, frame: Frame) -> Frame:
    """The rail frame of ``partner`` at ``frame``'s trigger position, in the paired sequence.

    Raises:
        SplitError: no paired sequence (:func:`partner_sequence`).
    """
    other_seq = partner.sequences[partner_sequence(split, partner, frame.sequence)]
    triggers = other_seq.trigger_indices
    return other_seq[int(np.flatnonzero(triggers == frame.trigger_index)[0])]


def plan_units(
    paths: Sequence[Path],
    *,
    methods: Sequence[str] | Mapping[str, Method],
    detectors: Sequence[str],
    params: Mapping[str, Mapping[str, Any]],
    frames: int | None = None,
    batch: int = 4,
    n_thresholds: int = 100,
    thresholds: str = "fixed",
    cap_radius: bool = True,
    protocol: str = "lbds",
) -> tuple[list[Unit], dict[str, dict[str, Any]]]:
    """Open the splits, resolve the multi-image partners, and cut the work into units.

    Args:
        paths: the split files.
        methods: the methods (:func:`lbds.tools.benchmark.methods.resolve_methods`), or names of
            registered ones; detectors: checked names.
        params: every method's parameters (:func:`method_params`).
        frames: at most this many frames per sequence, evenly spaced; None = all.
        batch: frames per unit.
        n_thresholds: thresholds per detector.
        thresholds: ``"fixed"`` or ``"sweep"`` (:class:`Unit`).
        cap_radius: cap the matching radius at half the corner spacing.
        protocol: ``"lbds"`` or ``"thesis"`` (:class:`Unit`).

    Returns:
        The units, and per split label its information (path, sequences, frames, blur).

    Raises:
        SplitError: a missing or broken split, or a missing partner split or frame.
        ConfigError: bad options.
    """
    if batch < 1:
        raise ConfigError(f"--batch {batch}: need at least 1")
    registered = methods if isinstance(methods, Mapping) else resolve_methods(list(methods))
    method_identities = {name: _method_identity(m) for name, m in registered.items()}
    detector_thresholds(detectors[0], n_thresholds)  # checks n_thresholds
    if thresholds not in THRESHOLD_MODES:
        raise ConfigError(f"--thresholds {thresholds}: choose {' or '.join(THRESHOLD_MODES)}")
    if protocol not in PROTOCOLS:
        raise ConfigError(f"--protocol {protocol}: choose {' or '.join(PROTOCOLS)}")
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
        identities[str(path)] = file_identity(path)
        partner: Split | None = None
        sequences: dict[str, Any] = {}
        for seq_name, seq in split.sequences.items():
            chosen = _select_frames(len(seq), frames)
            triggers = seq.trigger_indices
            sequences[seq_name] = {
                "frames": chosen,
                "has_sharp": seq.has_sharp,
                "blur_px": [float(seq.blur_px[i]) for i in chosen],
                "rail": bool(np.all(triggers[chosen] >= 0)),
            }
            if "mid" in registered and np.any(triggers[chosen] >= 0):
                if partner is None:
                    partner = _open_partner(path)
                    identities[str(partner.path)] = file_identity(partner.path)
                _check_partner_frames(split, partner, seq_name, triggers, chosen)
            for b in range(0, len(chosen), batch):
                for method in registered:
                    if registered[method].track == REFERENCE_TRACK and not seq.has_sharp:
                        continue  # no sharp reference to score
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
                        protocol=protocol,
                        partner_path=str(partner.path) if rail_mid and partner else None,
                        method_spec=registered[method].spec,
                        method_identity=method_identities[method],
                        sample=b == 0 and len(sequences) == 1,  # the split's first frames
                    )
                    units.append(unit)
        info[label] = {
            "path": str(path),
            "name": split.attrs.get("split", label),
            "source": split.attrs.get("source", ""),
            "sequences": sequences,
        }
    keyed = [dataclasses.replace(u, key=unit_key(u, identities)) for u in units]
    return keyed, info


def _method_identity(method: Method) -> str:
    """Version and origin; for a method from a file also the file's size and mtime."""
    identity = f"{method.version}|{method.origin}"
    if method.spec is not None:
        target = method.spec.rpartition(":")[0]
        if target.endswith(".py") and Path(target).is_file():
            stat = Path(target).stat()
            identity += f"|{stat.st_size}|{stat.st_mtime_ns}"
    return identity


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
    other = partner_sequence(split, partner, sequence)
    available = set(partner.sequences[other].trigger_indices.tolist())
    for i in chosen:
        k = int(triggers[i])
        if k >= 0 and k not in available:
            raise SplitError(
                f"{partner.path}: sequence {other} has no frame at trigger_index {k}, the "
                f"partner of {split.path.name} {sequence} frame {i}; rebuild the pair of "
                f"splits from the same rail run or drop mid"
            )
