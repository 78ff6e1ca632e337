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


def _optional_int(value: Any) -> int | None:
    return None if value is None else int(value)


def load_manifest(path: str | os.PathLike[str]) -> Manifest:
    """Read and check a manifest.

    Raises:
        RecordingError: one line naming the file: missing, not JSON, not a manifest, or a part
            entry that is not one.
    """
    path = Path(path)
    try:
        document = json.loads(path.read_text())
    except OSError as err:
        raise RecordingError(f"{path}: cannot open ({err.strerror})") from err
    except ValueError as err:
        raise _bad(path, f"not JSON ({err})") from err
    if not isinstance(document, dict) or document.get("format") != MANIFEST_FORMAT:
        raise _bad(path, 'not a recording-parts manifest (no "format": "lbds recording parts")')
    if document.get("version") != MANIFEST_VERSION:
        raise _bad(path, f"manifest version {document.get('version')!r} (lbds reads 1)")
    try:
        split = document.get("split") or {}
        parts = [
            PartEntry(
                file=str(p["file"]),
                complete=bool(p.get("complete", False)),
                messages=int(p.get("messages", 0)),
                start_ns=_optional_int(p.get("start_ns")),
                end_ns=_optional_int(p.get("end_ns")),
                size_bytes=int(p.get("size_bytes", 0)),
                topics={str(k): int(v) for k, v in dict(p.get("topics", {})).items()},
            )
            for p in document["parts"]
        ]
        manifest = Manifest(
            id=str(document["id"]),
            recording=str(document.get("recording", recording_stem(path))),
            split_duration_ns=_optional_int(split.get("duration_ns")),
            split_bytes=_optional_int(split.get("size_bytes")),
            parts=parts,
            complete=bool(document.get("complete", False)),
        )
    except (KeyError, TypeError, ValueError, AttributeError) as err:
        raise _bad(path, f"a bad or missing entry ({err})") from err
    if not parts:
        raise _bad(path, "lists no parts")
    for entry in parts:
        if Path(entry.file).name != entry.file:
            raise _bad(path, f"part {entry.file!r} is not a file name beside the manifest")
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
