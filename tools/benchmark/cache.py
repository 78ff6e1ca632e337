"""The cache of work-unit results: keys from the units' inputs, one JSON file per unit.

Each entry carries ``content_hash``, the SHA-256 of the rest of it (canonical JSON), and is
checked on reading (:func:`entry_problem`): an entry that does not parse into the unit's record
(its frames, their scores and rates in range, every detector) or whose content no longer
matches its hash is not used: the unit is computed again and the run counts it.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from lbds.schemas import lbds_version
from lbds.schemas.outputs import write_text

if TYPE_CHECKING:
    from lbds.tools.benchmark.plan import Unit

__all__ = [
    "CACHE_FORMAT",
    "content_hash",
    "entry_problem",
    "file_identity",
    "load_cached",
    "store",
    "unit_key",
]

log = logging.getLogger(__name__)

#: Bumped when a unit's result changes meaning, so old cache entries are not reused.
CACHE_FORMAT = 4


def file_identity(path: Path) -> dict[str, Any]:
    """What identifies a split file's content in a cache key: its path, size and mtime."""
    st = path.stat()
    return {"path": str(path.resolve()), "size": st.st_size, "mtime_ns": st.st_mtime_ns}


def unit_key(unit: Unit, identities: Mapping[str, dict[str, Any]]) -> str:
    """The cache key of a unit: a hash of everything its result depends on.

    Args:
        unit: the work unit (its ``key`` is not used).
        identities: :func:`file_identity` of every split file, by the path the unit names.

    Returns:
        32 hex digits.
    """
    document = {
        "cache_format": CACHE_FORMAT,
        "lbds": lbds_version(),
        "split": identities[unit.path],
        "partner": identities[unit.partner_path] if unit.partner_path else None,
        "sequence": unit.sequence,
        "frames": list(unit.frames),
        "method": unit.method,
        "method_identity": unit.method_identity,
        "params": [list(p) for p in unit.params],
        "detectors": list(unit.detectors),
        "n_thresholds": unit.n_thresholds,
        "thresholds": unit.thresholds,
        "cap_radius": unit.cap_radius,
        "protocol": unit.protocol,
        "sample": unit.sample,
    }
    text = json.dumps(document, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:32]


def _cache_path(cache: Path, key: str) -> Path:
    return cache / f"{key}.json"


def content_hash(entry: Mapping[str, Any]) -> str:
    """SHA-256 (hex) of ``entry`` without its ``content_hash``, as canonical JSON."""
    rest = {k: v for k, v in entry.items() if k != "content_hash"}
    text = json.dumps(rest, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def _number(value: Any, low: float = -math.inf, high: float = math.inf) -> bool:
    return (
        isinstance(value, int | float)
        and not isinstance(value, bool)
        and math.isfinite(value)
        and low <= value <= high
    )


def _scores_problem(scores: Any, detectors: tuple[str, ...]) -> str | None:
    """What is wrong with one frame's ``detectors`` scores, or None."""
    if not isinstance(scores, dict) or set(scores) != set(detectors):
        return f"detectors are not {', '.join(detectors)}"
    for name, score in scores.items():
        if score is None:  # a frame without ground-truth corners
            continue
        if not isinstance(score, dict):
            return f"{name}: not a record"
        if not _number(score.get("fd_aroc"), 0.0, 1.0):
            return f"{name}: fd_aroc {score.get('fd_aroc')!r} is not in [0, 1]"
        if not _number(score.get("min_dist"), 0.0, math.sqrt(2.0)):
            return f"{name}: min_dist {score.get('min_dist')!r} is not in [0, √2]"
        fpr, tpr = score.get("fpr"), score.get("tpr")
        if not (isinstance(fpr, list) and isinstance(tpr, list) and len(fpr) == len(tpr) > 0):
            return f"{name}: fpr and tpr are not lists of one length"
        if not all(_number(v, 0.0, 1.0) for v in (*fpr, *tpr)):
            return f"{name}: a rate outside [0, 1]"
    return None


def entry_problem(entry: Any, unit: Unit) -> str | None:
    """What keeps a cache entry from being ``unit``'s result (:func:`store`'s), or None.

    The entry must carry its :func:`content_hash`, name the unit (key, split, sequence, method),
    and hold one row per frame of the unit in order, each with its blur, time, every detector's
    FD-AROC, MinDist and ROC rates in range, and quality figures that are numbers or null.
    """
    if not isinstance(entry, dict):
        return f"a JSON {type(entry).__name__}, not a record"
    if entry.get("content_hash") != content_hash(entry):
        return "its content does not match its content_hash"
    for field in ("key", "split", "sequence", "method"):
        if entry.get(field) != getattr(unit, field):
            return f"{field} {entry.get(field)!r} is not the unit's {getattr(unit, field)!r}"
    rows = entry.get("frames")
    if not isinstance(rows, list) or len(rows) != len(unit.frames):
        return f"frames is not a list of the unit's {len(unit.frames)} frames"
    for index, row in zip(unit.frames, rows, strict=True):
        if not isinstance(row, dict) or row.get("index") != index:
            return f"no row of frame {index}"
        if not (_number(row.get("blur_px"), 0.0) and _number(row.get("seconds"), 0.0)):
            return f"frame {index}: blur_px or seconds is not a number ≥ 0"
        for figure in ("psnr", "ssim", "ncc"):
            if row.get(figure) is not None and not _number(row[figure]):
                return f"frame {index}: {figure} {row[figure]!r} is not a number"
        problem = _scores_problem(row.get("detectors"), unit.detectors)
        if problem is not None:
            return f"frame {index}: {problem}"
    sample = entry.get("sample")
    if unit.sample and not (
        isinstance(sample, dict)
        and all(isinstance(sample.get(k), str) for k in ("blurred", "restored"))
        and isinstance(sample.get("sharp"), str | None)
    ):
        return "sample is not the unit's thumbnails"
    return None


def load_cached(cache: Path, unit: Unit) -> tuple[dict[str, Any] | None, str | None]:
    """The cached result of ``unit`` in the folder ``cache``, checked (:func:`entry_problem`).

    Returns:
        ``(result, None)``; ``(None, None)`` when there is no entry; ``(None, why)`` for an
        entry that is unreadable or does not check, ``why`` naming the file and the problem.
    """
    path = _cache_path(cache, unit.key)
    if not path.is_file():
        return None, None
    try:
        entry = json.loads(path.read_text())
    except (OSError, ValueError, RecursionError) as err:
        return None, f"{path}: unreadable ({type(err).__name__})"
    problem = entry_problem(entry, unit)
    if problem is not None:
        return None, f"{path}: {problem}"
    result: dict[str, Any] = {k: v for k, v in entry.items() if k != "content_hash"}
    return result, None


def store(cache: Path, result: dict[str, Any]) -> None:
    """Store a unit's result (:func:`lbds.tools.benchmark.run_unit`) in the folder ``cache``,
    with its :func:`content_hash`."""
    entry = {**result, "content_hash": content_hash(result)}
    write_text(_cache_path(cache, result["key"]), json.dumps(entry), label="cache")
