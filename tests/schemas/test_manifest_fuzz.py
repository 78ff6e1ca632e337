"""Issue 23, item 7: any manifest JSON is either read or refused with an LbdsError.

The manifest of a small recording in parts (three real parts beside it) is changed by hypothesis:
a field given any JSON value (huge and non-finite numbers, empty or odd texts, lists, objects,
deep nesting), a field dropped, a part listed twice or from another folder, or the file replaced
by arbitrary text. :func:`~lbds.schemas.recording.parts.load_manifest`,
:class:`~lbds.schemas.recording.reader.Recording` and
:func:`~lbds.schemas.recording.recover.recover_parts` must give a manifest (whose values are
then what the dataclass says), a recording, a recovered recording that reads, or raise an
:class:`~lbds.schemas.errors.LbdsError`, never another exception.
"""

import json
from pathlib import Path
from typing import Any

import hypothesis.strategies as st
import pytest
from hypothesis import HealthCheck, event, given, settings

from lbds.schemas.errors import LbdsError
from lbds.schemas.recording.parts import load_manifest
from lbds.schemas.recording.parts_writer import PartsWriter
from lbds.schemas.recording.reader import Recording
from lbds.schemas.recording.recover import recover_parts
from lbds.schemas.recording.writer import header
from lbds.schemas.topics import CAMERA_ORIENTATION


@pytest.fixture(scope="module")
def manifest(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A recording in three 1 s parts (20 messages a second); its manifest."""
    folder = tmp_path_factory.mktemp("manifest-fuzz")
    with PartsWriter(folder / "run.mcap", split_duration_ns=1_000_000_000) as writer:
        start = 1_700_000_000_000_000_000
        for k in range(60):
            ns = start + k * 50_000_000
            writer.rotate_if_due(elapsed_ns=ns - start)
            message = {"header": header(ns, "camera_body"),
                       "quaternion": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}  # fmt: skip
            writer.write(CAMERA_ORIENTATION, message, log_time_ns=ns, sequence=k)
    return writer.path


ODD_NAMES = ["", ".", "..", "/etc/passwd", "../run_0000.mcap", "run_0000.mcap", "run_0001.mcap",
             "a\x00b.mcap", "a\nb.mcap", "x.txt", "run.parts.json"]  # fmt: skip
JSON = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(min_value=-(2**70), max_value=2**70)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=12)
    | st.sampled_from(ODD_NAMES),
    lambda children: (
        st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4)
    ),
    max_leaves=12,
)
#: Values a manifest might well hold (many changed manifests are then still read).
PLAUSIBLE = st.none() | st.booleans() | st.integers(0, 2**63 - 1) | st.sampled_from(ODD_NAMES[5:7])
TOP = ["format", "version", "id", "recording", "complete", "split", "messages", "parts"]
PART = ["file", "complete", "messages", "start_ns", "end_ns", "size_bytes", "topics"]


@st.composite
def changed(draw: st.DrawFn, document: dict[str, Any]) -> str:
    """The manifest's text after one to three changes."""
    doc = json.loads(json.dumps(document))
    depth = 0  # nesting too deep for json.dumps is put in as text
    for _ in range(draw(st.integers(1, 3))):
        how = draw(st.sampled_from(["top", "part", "part", "drop", "drop", "twice", "split",
                                    "nest", "topics", "order", "remove"]))  # fmt: skip
        entries = doc.get("parts") if isinstance(doc.get("parts"), list) else None
        entry = draw(st.sampled_from(entries)) if entries else None
        if how == "top":
            doc[draw(st.sampled_from(TOP))] = draw(JSON)
        elif how == "part" and isinstance(entry, dict):
            entry[draw(st.sampled_from(PART))] = draw(PLAUSIBLE | JSON)
        elif how == "drop":
            target = entry if isinstance(entry, dict) and draw(st.booleans()) else doc
            keys = sorted(target)
            if keys:
                target.pop(draw(st.sampled_from(keys)))
        elif how == "twice" and entries:
            entries.append(json.loads(json.dumps(entry)))
        elif how == "split":
            doc["split"] = {"duration_ns": draw(PLAUSIBLE | JSON), "size_bytes": draw(JSON)}
        elif how == "order" and entries:
            entries[:] = draw(st.permutations(entries))
        elif how == "remove" and entries:
            entries.remove(entry)
        elif how == "nest":
            doc[draw(st.sampled_from(TOP))] = "@nested@"
            depth = draw(st.integers(100, 100_000))
        elif how == "topics" and isinstance(entry, dict):
            entry["topics"] = draw(st.dictionaries(st.text(max_size=6), JSON, max_size=3))
    return json.dumps(doc).replace('"@nested@"', "[" * depth + "]" * depth)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_any_manifest_is_read_or_refused_with_an_lbds_error(manifest: Path, data: Any) -> None:
    document = json.loads(manifest.read_text())
    text = data.draw(
        st.one_of(changed(document), changed(document), st.text(max_size=200)), label="manifest"
    )
    path = manifest.with_name("fuzzed.parts.json")
    path.write_text(text)
    try:
        read = load_manifest(path)
    except LbdsError as err:
        assert "\n" not in str(err) and str(path) in str(err)
        event("refused by load_manifest")
    else:
        event("read by load_manifest")
        assert read.parts
        for part in read.parts:
            assert part.file.endswith(".mcap") and "/" not in part.file
            assert isinstance(part.messages, int) and part.messages >= 0
    try:
        with Recording(path) as recording:
            assert recording.parts and sum(t.message_count for t in recording.topics.values())
            recording.metadata()
    except LbdsError as err:
        assert "\n" not in str(err)
    out = manifest.parent / "fixed" / "fixed.parts.json"
    out.parent.mkdir(exist_ok=True)
    try:
        recovered = recover_parts(path, out, overwrite=True)
    except LbdsError as err:
        assert "\n" not in str(err)
    else:  # what recover writes, every reader reads
        event("recovered")
        with Recording(out) as recording:
            assert len(recording.parts) == len(recovered)
    assert not list(out.parent.glob("*.partial"))


def test_the_unchanged_manifest_reads(manifest: Path) -> None:
    with Recording(manifest) as recording:
        assert [p.name for p in recording.parts] == [f"run_{i:04d}.mcap" for i in range(3)]
        assert recording.topics[CAMERA_ORIENTATION.name].message_count == 60
