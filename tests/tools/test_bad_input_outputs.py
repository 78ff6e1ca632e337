"""Issue 23, rows A, D, E, F and U: outputs that are files inside a folder input or a video's
gyro log, recover over existing parts and of manifests that no reader takes, and manifest values
that are not what they must be.

Run as users run lbds: the installed script in a subprocess; each case is judged by the exit
status, the one line on stderr, the inputs' checksums and what is left in the folder. The
recordings in parts are small and synthetic (a quaternion stream written by
:class:`~lbds.schemas.recording.parts_writer.PartsWriter`), so each test takes a few seconds.
"""

import contextlib
import hashlib
import io
import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from lbds.schemas.recording.parts_writer import PartsWriter
from lbds.schemas.recording.reader import Recording
from lbds.schemas.recording.writer import header
from lbds.schemas.topics import CAMERA_ORIENTATION

LBDS = str(Path(sys.executable).with_name("lbds"))


def lbds(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([LBDS, *map(str, args)], capture_output=True, text=True, timeout=300)


def lbds_here(*args: str | Path) -> subprocess.CompletedProcess[str]:
    """``lbds ARGS`` through :func:`lbds.tools.cli.main` in this process (no start-up cost)."""
    from lbds.tools.cli import main

    stdout, stderr = io.StringIO(), io.StringIO()
    argv, sys.argv = sys.argv, ["lbds", *map(str, args)]
    code = 0
    try:
        with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
            main()
    except SystemExit as done:
        code = int(done.code or 0)
    finally:
        sys.argv = argv
    return subprocess.CompletedProcess(args, code, stdout.getvalue(), stderr.getvalue())


def one_line_error(result: subprocess.CompletedProcess[str], *expected: str) -> str:
    """Exit 1 and exactly one line on stderr, ``lbds: error: …`` with every ``expected``."""
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 1, (result.returncode, result.stderr[-2000:])
    assert len(lines) == 1 and lines[0].startswith("lbds: error: "), result.stderr[-2000:]
    for text in expected:
        assert text in lines[0], (text, lines[0])
    return lines[0]


def checksums(folder: Path) -> dict[str, str]:
    """sha256 of every file in ``folder`` (at any depth), by relative path."""
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def partials(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.rglob("*.partial"))


# --- row A: an output that is a file inside a folder input ------------------------------------


def _mcap_bag(path: Path, frames: int = 4) -> Path:
    """A ROS 2 bag in MCAP storage (rosbags names its data file ``path/<name>.mcap``; ros2 bag
    record ``<name>_0.mcap``): a few 4×2 mono8 images."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    types = store.types
    with Writer(path, version=8, storage_plugin=StoragePlugin.MCAP) as writer:
        connection = writer.add_connection("/cam/image", "sensor_msgs/msg/Image", typestore=store)
        for k in range(frames):
            ns = 1_000_000_000 + k * 50_000_000
            stamp = types["builtin_interfaces/msg/Time"](sec=1, nanosec=k * 50_000_000)
            image = types["sensor_msgs/msg/Image"](
                header=types["std_msgs/msg/Header"](stamp=stamp, frame_id="x"), height=2,
                width=4, encoding="mono8", is_bigendian=0, step=4,
                data=np.full(8, 10 * k, np.uint8),
            )  # fmt: skip
            writer.write(connection, ns, store.serialize_cdr(image, "sensor_msgs/msg/Image"))
    return path


def test_rowA_import_refuses_to_write_over_a_file_inside_the_bag(tmp_path: Path) -> None:
    bag = _mcap_bag(tmp_path / "bag")
    (data,) = bag.glob("*.mcap")
    before = checksums(tmp_path)
    elsewhere = tmp_path / "hard.mcap"
    os.link(data, elsewhere)
    for out in (data, Path(f"{bag}/./{data.name}"), elsewhere):
        line = one_line_error(
            lbds("import", bag, "--out", out, "--exposure", "0.01"), "that is the input"
        )
        assert f"{data} (in the input {bag})" in line
        assert checksums(bag) == {k.removeprefix("bag/"): v for k, v in before.items()
                                  if k.startswith("bag/")}  # fmt: skip
    inside = bag / "new.mcap"  # a new file in the bag would be part of it (and of its sha256)
    one_line_error(
        lbds("import", bag, "--out", inside, "--exposure", "0.01"), f"--out {inside}: inside"
    )
    assert not inside.exists() and partials(tmp_path) == []
    ok = tmp_path / "ok.mcap"  # a new file beside the bag is no input: the import runs
    result = lbds("import", bag, "--out", ok, "--exposure", "0.01")
    assert result.returncode == 0, result.stderr
    with Recording(ok) as recording:
        assert recording.topics["/camera/image_raw"].message_count == 4


# --- row U: the gyro log found beside a video ---------------------------------------------------


def _clip_with_log(folder: Path) -> tuple[Path, Path]:
    """A 4-frame video and a Gyroflow log beside it (``clip.gcsv``, 1 kHz of zero rates)."""
    video = folder / "clip.mp4"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, (64, 48),
                             isColor=False)  # fmt: skip
    assert writer.isOpened()
    for k in range(4):
        writer.write(np.full((48, 64), 40 * (k + 1), np.uint8))
    writer.release()
    log = video.with_suffix(".gcsv")
    rows = [f"{t},0,0,0,0,0,4096" for t in range(0, 500_000, 1000)]
    log.write_text("\n".join(["GYROFLOW IMU LOG", "version,1.3", "id,lbds_test", "orientation,XYZ",
                              "tscale,1e-06", "gscale,0.001", "ascale,0.000244140625",
                              "t,gx,gy,gz,ax,ay,az", *rows]) + "\n")  # fmt: skip
    return video, log


def test_rowU_import_refuses_a_hard_link_of_the_videos_own_gyro_log(tmp_path: Path) -> None:
    video, log = _clip_with_log(tmp_path)
    before = checksums(tmp_path)
    hard = tmp_path / "out.mcap"
    os.link(log, hard)
    line = one_line_error(
        lbds("import", video, "--out", hard, "--exposure", "0.01"), "that is the input"
    )
    assert str(log) in line
    assert hashlib.sha256(log.read_bytes()).hexdigest() == before["clip.gcsv"]
    assert partials(tmp_path) == []
    hard.unlink()
    fresh = tmp_path / "fresh.mcap"  # the same import to a new file runs
    result = lbds("import", video, "--out", fresh, "--exposure", "0.01")
    assert result.returncode == 0, result.stderr
    assert checksums(tmp_path) | {"fresh.mcap": ""} == before | {"fresh.mcap": ""}


# --- recordings in parts ------------------------------------------------------------------------


def parts_recording(out: Path, *, seconds: int = 3) -> Path:
    """A recording in 1 s parts of 200 Hz quaternion messages; its manifest."""
    with PartsWriter(out, split_duration_ns=1_000_000_000, chunk_bytes=4096) as writer:
        writer.add_metadata("lbds.run", {"source": "test"})
        start = 1_700_000_000_000_000_000
        for k in range(200 * seconds):
            ns = start + k * 5_000_000
            writer.rotate_if_due(elapsed_ns=ns - start)
            message = {
                "header": header(ns, "camera_body"),
                "quaternion": {"x": 0.0, "y": 0.0, "z": np.sin(k / 50), "w": 1.0},
            }
            writer.write(CAMERA_ORIENTATION, message, log_time_ns=ns, sequence=k)  # fmt: skip
    return writer.path


def _cut(path: Path, fraction: float) -> None:
    path.write_bytes(path.read_bytes()[: int(path.stat().st_size * fraction)])


def test_rowD_a_failed_recover_keeps_the_existing_set_and_a_good_one_needs_overwrite(
    tmp_path: Path,
) -> None:
    manifest = parts_recording(tmp_path / "run.mcap")
    mine = parts_recording(tmp_path / "mine.mcap")  # the user's other recording, in parts
    _cut(tmp_path / "run_0002.mcap", 0.6)  # a crash in the last part
    before = checksums(tmp_path)  # mine_0000.mcap … and mine.parts.json among them
    # a part that is nothing recoverable: the recovery fails after part 0 and 1 were rewritten
    (tmp_path / "bad").mkdir()
    for name in ("run.parts.json", "run_0000.mcap", "run_0001.mcap"):
        (tmp_path / "bad" / name).write_bytes((tmp_path / name).read_bytes())
    (tmp_path / "bad" / "run_0002.mcap").write_bytes(b"\x89MCAP0\r\n" + bytes(5000))
    bad = tmp_path / "bad" / "run.parts.json"
    result = lbds("recover", bad, "--out", mine, "--overwrite")
    one_line_error(result, "run_0002.mcap", "nothing recoverable")
    assert {k: v for k, v in checksums(tmp_path).items() if not k.startswith("bad/")} == before
    assert partials(tmp_path) == []
    # a recovery that would succeed is refused while mine's files exist, without --overwrite
    line = one_line_error(lbds("recover", manifest, "--out", mine), "--out", "exist already")
    assert "mine.parts.json" in line and "overwrite them (--overwrite: replaced once" in line
    assert {k: v for k, v in checksums(tmp_path).items() if not k.startswith("bad/")} == before
    result = lbds("recover", manifest, "--out", mine, "--overwrite")
    assert result.returncode == 0, result.stderr
    with Recording(mine) as recovered, Recording(tmp_path / "run_0000.mcap") as first:
        assert [p.name for p in recovered.parts] == [f"mine_{i:04d}.mcap" for i in range(3)]
        assert 400 < recovered.topics[CAMERA_ORIENTATION.name].message_count < 600
        assert recovered.metadata()["lbds.part"]["id"] == first.metadata()["lbds.part"]["id"]
    assert checksums(tmp_path)["run_0000.mcap"] == before["run_0000.mcap"]
    assert partials(tmp_path) == []


def test_rowD_recover_of_one_file_over_an_existing_one_needs_overwrite(tmp_path: Path) -> None:
    parts_recording(tmp_path / "run.mcap", seconds=1)
    part = tmp_path / "run_0000.mcap"
    existing = tmp_path / "old.mcap"
    existing.write_bytes(b"an older recording")
    one_line_error(lbds("recover", part, "--out", existing), "--out", "exists", "--overwrite")
    assert existing.read_bytes() == b"an older recording"
    assert lbds("recover", part, "--out", existing, "--overwrite").returncode == 0
    with Recording(existing) as recovered:
        assert recovered.topics[CAMERA_ORIENTATION.name].message_count == 200


def _edited(manifest: Path, target: Path, edit: object) -> Path:
    document = json.loads(manifest.read_text())
    edit(document)  # type: ignore[operator]
    target.write_text(json.dumps(document))
    return target


def test_rowE_recover_refuses_what_every_reader_refuses(tmp_path: Path) -> None:
    manifest = parts_recording(tmp_path / "run.mcap")
    parts_recording(tmp_path / "other.mcap")
    before = checksums(tmp_path)

    def mixed(document: dict) -> None:  # part 1 of another recording, under this one's id
        document["parts"][1]["file"] = "other_0001.mcap"

    def twice(document: dict) -> None:
        document["parts"][2] = dict(document["parts"][1])

    for name, edit, expected in (
        ("mixed", mixed, "is a part of another recording"),
        ("twice", twice, 'part "run_0001.mcap" is listed 2 times'),
    ):
        edited = _edited(manifest, tmp_path / f"{name}.parts.json", edit)
        reader = one_line_error(lbds("info", edited))
        line = one_line_error(lbds("recover", edited, "--out", tmp_path / "fixed.parts.json"))
        assert expected in line, line
        if name == "twice":
            assert line == reader  # the same refusal, in the same place
        assert not list(tmp_path.glob("fixed*")) and partials(tmp_path) == []
    assert {k: v for k, v in checksums(tmp_path).items() if k in before} == before


# --- row F: manifest values ---------------------------------------------------------------------


@pytest.mark.parametrize(
    ("case", "expected"),
    [
        ("empty file name", 'part 0 file is "", not a non-empty text'),
        ("dot-dot", 'part 0 file ".." is not a .mcap file name'),
        ("huge count", "part 0 messages is Infinity, not a whole number"),
        ("negative size", "part 0 size_bytes is -1, not a whole number"),
        ("float stamp", "part 0 start_ns is 1.5, not a whole number"),
        ("nested", "nested too deeply"),
        ("id a number", "id is 7, not a non-empty text"),
        ("parts an object", "parts is {}, not a list"),
    ],
)
def test_rowF_every_command_refuses_a_bad_manifest_value_in_one_line(
    tmp_path: Path, case: str, expected: str
) -> None:
    manifest = parts_recording(tmp_path / "run.mcap", seconds=2)
    text = manifest.read_text()
    document = json.loads(text)
    entry = document["parts"][0]
    if case == "empty file name":
        entry["file"] = ""
    elif case == "dot-dot":
        entry["file"] = ".."
    elif case == "huge count":
        entry["messages"] = 1e400  # json writes Infinity; Python's json reads it back
    elif case == "negative size":
        entry["size_bytes"] = -1
    elif case == "float stamp":
        entry["start_ns"] = 1.5
    elif case == "id a number":
        document["id"] = 7
    elif case == "parts an object":
        document["parts"] = {}
    bad = tmp_path / "bad.parts.json"  # the commands run in this process: 5 × 8 start-ups spared
    if case == "nested":
        entry["topics"] = "@"
        body = json.dumps(document)
        bad.write_text(body.replace('"@"', "[" * 100_000 + "]" * 100_000))
    else:
        bad.write_text(json.dumps(document))
    before = checksums(tmp_path)
    commands = [
        ("info", bad),
        ("sync", bad, "--out", tmp_path / "s.sync.json"),
        ("recover", bad, "--out", tmp_path / "fixed.parts.json"),
        ("view", bad, "--no-browser"),
    ]
    if case == "empty file name":  # export starts its worker pool first: once is enough (13 s)
        commands.append(("export", bad, "--split", "SensoRHex", "--out", tmp_path / "x.h5"))
    for args in commands:
        line = one_line_error(lbds_here(*args), str(bad))
        assert expected in line, (args[0], line)
    assert checksums(tmp_path) == before and partials(tmp_path) == []
