"""The cache of work-unit results: keys from the units' inputs, one JSON file per unit."""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from lbds.schemas import lbds_version
from lbds.schemas.outputs import write_text

if TYPE_CHECKING:
    from lbds.tools.benchmark.plan import Unit

__all__ = ["CACHE_FORMAT", "file_identity", "load_cached", "store", "unit_key"]

log = logging.getLogger(__name__)

#: Bumped when a unit's result changes meaning, so old cache entries are not reused.
CACHE_FORMAT = 3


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


def load_cached(cache: Path, unit: Unit) -> dict[str, Any] | None:
    """The cached result of ``unit`` in the folder ``cache``, or None (missing or unreadable)."""
    path = _cache_path(cache, unit.key)
    if not path.is_file():
        return None
    try:
        result: dict[str, Any] = json.loads(path.read_text())
    except (OSError, ValueError):
        log.warning("%s: unreadable cache entry, recomputing", path)
        return None
    return result if result.get("key") == unit.key else None


def store(cache: Path, result: dict[str, Any]) -> None:
    """Store a unit's result (:func:`lbds.tools.benchmark.run_unit`) in the folder ``cache``."""
    write_text(_cache_path(cache, result["key"]), json.dumps(result), label="cache")
