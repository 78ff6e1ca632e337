"""Recordings in parts: numbered parts and their manifest (``lbds record`` with a split duration).

A long session can be written as several MCAP files, ``RUN_0000.mcap``, ``RUN_0001.mcap``, …,
each a complete recording on its own (its own summary and the same metadata records, so any part
opens alone in lbds, Foxglove or rosbags), plus a small manifest ``RUN.parts.json`` that names
them in order. Like rosbag2's ``metadata.yaml`` the manifest is the recording's handle: every
command that reads a recording takes it (:class:`lbds.schemas.recording.reader.Recording`) and
reads the parts as one stream.

The manifest is JSON (as every other small lbds document: sync results, truth files), written
atomically (a temporary file beside it, renamed) whenever a part opens or closes::

    {"format": "lbds recording parts", "version": 1, "id": "<hex>", "recording": "RUN",
     "complete": true, "split": {"duration_ns": 60000000000, "size_bytes": null},
     "parts": [{"file": "RUN_0000.mcap", "complete": true, "messages": 123456,
                "start_ns": …, "end_ns": …, "size_bytes": …, "topics": {"/fog": 36000, …}}, …]}

``file`` is relative to the manifest's folder. ``complete`` is false while recording (and after
a crash: :func:`lbds.schemas.recording.recover.recover_parts` rewrites every part). Each part
also carries the metadata record ``lbds.part`` (the recording's ``id``, its ``part`` number and
the split settings), so that parts given as files are known to belong together.
"""

import collections
import json
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lbds.schemas.errors import RecordingError
from lbds.schemas.outputs import write_text

MANIFEST_SUFFIX = ".parts.json"
MANIFEST_FORMAT = "lbds recording parts"
MANIFEST_VERSION = 1
_PART = re.compile(r"_(\d{4,})\.mcap$")


def recording_stem(path: str | os.PathLike[str]) -> str:
    """The recording's name without its suffix: ``RUN`` of ``RUN.mcap`` and ``RUN.parts.json``."""
    name = Path(path).name
    if name.endswith(MANIFEST_SUFFIX):
        return name[: -len(MANIFEST_SUFFIX)]
    return Path(name).stem


def manifest_path(out: str | os.PathLike[str]) -> Path:
    """``RUN.parts.json`` beside ``RUN.mcap``."""
    return Path(out).with_name(recording_stem(out) + MANIFEST_SUFFIX)


def part_path(out: str | os.PathLike[str], index: int) -> Path:
    """``RUN_0000.mcap`` (part ``index``) beside ``RUN.mcap``."""
    return Path(out).with_name(f"{recording_stem(out)}_{index:04d}.mcap")


def existing_outputs(out: str | os.PathLike[str]) -> list[Path]:
    """The manifest and the numbered parts of ``out`` that exist already."""
    stem = recording_stem(out)
    folder = Path(out).parent
    found = [manifest_path(out)] if manifest_path(out).exists() else []
    if folder.is_dir():
        found += sorted(
            p for p in folder.glob(f"{glob_escape(stem)}_*.mcap") if _PART.search(p.name)
        )
    return found


def glob_escape(text: str) -> str:
    """``text`` with glob's special characters escaped."""
    return re.sub(r"([*?\[])", r"[\1]", text)


def is_manifest(path: str | os.PathLike[str]) -> bool:
    """A manifest is named by its suffix: ``.json`` (``RUN.parts.json`` as lbds writes it)."""
    return Path(path).suffix.lower() == ".json"


@dataclass
class PartEntry:
    """One part as the manifest lists it."""

    file: str
    complete: bool = False
    messages: int = 0
    start_ns: int | None = None
    end_ns: int | None = None
    size_bytes: int = 0
    topics: dict[str, int] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return dict(self.__dict__)


@dataclass
class Manifest:
    """The manifest of a recording in parts (see the module docstring)."""

    id: str
    recording: str
    split_duration_ns: int | None
    split_bytes: int | None
    parts: list[PartEntry] = field(default_factory=list)
    complete: bool = False

    def to_json(self) -> dict[str, Any]:
        starts = [p.start_ns for p in self.parts if p.start_ns is not None]
        ends = [p.end_ns for p in self.parts if p.end_ns is not None]
        return {
            "format": MANIFEST_FORMAT,
            "version": MANIFEST_VERSION,
            "id": self.id,
            "recording": self.recording,
            "complete": self.complete,
            "split": {"duration_ns": self.split_duration_ns, "size_bytes": self.split_bytes},
            "messages": sum(p.messages for p in self.parts),
            "start_ns": min(starts, default=None),
            "end_ns": max(ends, default=None),
            "parts": [p.to_json() for p in self.parts],
        }

    def part_record(self, index: int) -> dict[str, Any]:
        """The ``lbds.part`` metadata record of part ``index``."""
        return {
            "id": self.id,
            "recording": self.recording,
            "part": index,
            "split_duration_ns": self.split_duration_ns,
            "split_bytes": self.split_bytes,
        }


def write_manifest(path: Path, manifest: Manifest) -> None:
    """Write the manifest atomically (temporary file beside it, renamed over it)."""
    write_text(path, json.dumps(manifest.to_json(), indent=1) + "\n")


def _bad(path: Path, what: str) -> RecordingError:
    return RecordingError(
        f"{path}: {what}; give the {MANIFEST_SUFFIX} written with a recording's parts, or the "
        "part files (.mcap) themselves"
    )


#: A manifest is a few kB a part; anything larger is not one (and is not read whole).
MAX_MANIFEST_BYTES = 64 << 20
_INT64_MAX = 2**63 - 1


def _count(value: Any, what: str, *, optional: bool = False) -> int | None:
    """A JSON integer from 0 to 2⁶³−1 (None where ``optional``), else ValueError naming it."""
    if value is None and optional:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= _INT64_MAX:
        raise ValueError(f"{what} is {_shown(value)}, not a whole number from 0 to 2^63-1")
    return value


def _text(value: Any, what: str) -> str:
    if not isinstance(value, str) or not value:
        raise ValueError(f"{what} is {_shown(value)}, not a non-empty text")
    return value


def _object(value: Any, what: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ValueError(f"{what} is {_shown(value)}, not an object")
    return value


def _shown(value: Any) -> str:
    """A value for a message: its JSON, cut to 40 characters."""
    try:
        text = json.dumps(value)
    except (TypeError, ValueError, RecursionError):
        text = type(value).__name__
    return text if len(text) <= 40 else text[:37] + "..."


def _part_entry(value: Any, index: int) -> PartEntry:
    """One entry of ``parts``, checked (ValueError naming the field at fault)."""
    what = f"part {index}"
    entry = _object(value, what)
    file = _text(entry.get("file"), f"{what} file")
    if (
        Path(file).name != file
        or file in (".", "..")
        or any(ord(c) < 32 for c in file)  # NUL, a line break, ...
        or not file.lower().endswith(".mcap")
    ):
        raise ValueError(f"{what} file {_shown(file)} is not a .mcap file name beside the manifest")
    complete = entry.get("complete", False)
    if not isinstance(complete, bool):
        raise ValueError(f"{what} complete is {_shown(complete)}, not true or false")
    topics = _object(entry.get("topics", {}), f"{what} topics")
    return PartEntry(
        file=file,
        complete=complete,
        messages=_count(entry.get("messages", 0), f"{what} messages") or 0,
        start_ns=_count(entry.get("start_ns"), f"{what} start_ns", optional=True),
        end_ns=_count(entry.get("end_ns"), f"{what} end_ns", optional=True),
        size_bytes=_count(entry.get("size_bytes", 0), f"{what} size_bytes") or 0,
        topics={
            str(topic): _count(n, f"{what} topic {_shown(topic)}") or 0
            for topic, n in topics.items()
        },
    )


def _read_document(path: Path) -> Any:
    """The manifest's JSON, or RecordingError: missing, too large, not JSON, nested too deep."""
    try:
        with path.open("rb") as file:
            data = file.read(MAX_MANIFEST_BYTES + 1)
    except OSError as err:
        raise RecordingError(f"{path}: cannot open ({err.strerror})") from err
    if len(data) > MAX_MANIFEST_BYTES:
        raise _bad(path, f"over {MAX_MANIFEST_BYTES >> 20} MiB, too large for a manifest")
    try:
        return json.loads(data)
    except RecursionError as err:
        raise _bad(path, "not JSON lbds reads (nested too deeply)") from err
    except ValueError as err:  # also UnicodeDecodeError
        raise _bad(path, f"not JSON ({' '.join(str(err).split())})") from err


def load_manifest(path: str | os.PathLike[str]) -> Manifest:
    """Read and check a manifest: the one place where its values are checked, so that every
    reader (info, sync, export, view, recover) refuses the same manifests with the same line.

    Raises:
        RecordingError: one line naming the file: missing, not JSON, not a manifest, a field
            that is not what it must be (a part's file that is not a ``.mcap`` name beside the
            manifest, a count that is not a whole number from 0 to 2⁶³−1), or a part listed
            twice.
    """
    path = Path(path)
    document = _read_document(path)
    if not isinstance(document, dict) or document.get("format") != MANIFEST_FORMAT:
        raise _bad(path, 'not a recording-parts manifest (no "format": "lbds recording parts")')
    version = document.get("version")
    if isinstance(version, bool) or version != MANIFEST_VERSION:
        raise _bad(path, f"manifest version {_shown(version)} (lbds reads {MANIFEST_VERSION})")
    try:
        split = _object(document.get("split") or {}, "split")
        entries = document.get("parts")
        if not isinstance(entries, list):
            raise ValueError(f"parts is {_shown(entries)}, not a list")
        parts = [_part_entry(entry, index) for index, entry in enumerate(entries)]
        complete = document.get("complete", False)
        if not isinstance(complete, bool):
            raise ValueError(f"complete is {_shown(complete)}, not true or false")
        manifest = Manifest(
            id=_text(document.get("id"), "id"),
            recording=_text(document.get("recording", recording_stem(path)), "recording"),
            split_duration_ns=_count(split.get("duration_ns"), "split duration_ns", optional=True),
            split_bytes=_count(split.get("size_bytes"), "split size_bytes", optional=True),
            parts=parts,
            complete=complete,
        )
    except ValueError as err:
        raise _bad(path, str(err)) from err
    if not parts:
        raise _bad(path, "lists no parts")
    name, times = collections.Counter(entry.file for entry in parts).most_common(1)[0]
    if times > 1:
        raise _bad(path, f"part {_shown(name)} is listed {times} times")
    return manifest


@dataclass(frozen=True)
class Parts:
    """What a source names: its label (for messages), its files in order, its manifest."""

    label: Path
    files: list[Path]
    manifest: Manifest | None


def resolve_parts(source: str | os.PathLike[str] | Sequence[str | os.PathLike[str]]) -> Parts:
    """The files of a recording given as one ``.mcap``, a manifest, or several ``.mcap`` parts.

    Raises:
        RecordingError: a bad manifest, a part it lists that is missing, or no file given.
    """
    one = isinstance(source, (str, os.PathLike))
    paths = [Path(source)] if one else [Path(p) for p in source]  # type: ignore[arg-type,union-attr]
    if not paths:
        raise RecordingError("no recording given; give a .mcap, its parts, or a .parts.json")
    manifests = [p for p in paths if is_manifest(p)]
    if manifests and len(paths) > 1:
        raise RecordingError(
            f"{manifests[0]}: a manifest names its parts itself; give it alone, or only .mcap parts"
        )
    if not manifests:
        return Parts(paths[0], paths, None)
    path = manifests[0]
    manifest = load_manifest(path)
    files = [path.with_name(entry.file) for entry in manifest.parts]
    for index, file in enumerate(files):
        if not file.exists():
            raise RecordingError(
                f"{path}: part {index} ({file.name}) is missing; put it back beside the manifest "
                "(or read the other parts by giving them as .mcap files)"
            )
    return Parts(path, files, manifest)


def recording_files(source: str | os.PathLike[str]) -> list[Path]:
    """The files that hold a recording: the ``.mcap`` itself, or every part a manifest lists."""
    return resolve_parts(source).files
