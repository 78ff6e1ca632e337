"""A recording in parts reads as the recording it was cut from (issue 14, item 3).

The simulated robot run is cut into 2 s parts by :class:`PartsWriter` exactly as the recorder
drives it (``rotate_if_due`` between messages); ``lbds info``, ``sync``, ``export``, ``view``
and ``recover`` then take the manifest, and give what they give on the whole file.
"""

import json
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
from mcap.reader import make_reader

from lbds.schemas.errors import RecordingError
from lbds.schemas.recording.parts_writer import PartsWriter
from lbds.schemas.recording.reader import Recording
from lbds.schemas.topics import META_PART, Topic

LBDS = str(Path(sys.executable).with_name("lbds"))


def lbds(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([LBDS, *args], capture_output=True, text=True, timeout=600)


def split_copy(source: Path, out: Path, *, seconds: float) -> Path:
    """``source`` written again in parts of ``seconds`` of log time; its manifest."""
    with source.open("rb") as file, PartsWriter(out, split_duration_ns=round(seconds * 1e9)) as w:
        reader = make_reader(file)
        for record in reader.iter_metadata():
            w.add_metadata(record.name, {k: json.loads(v) for k, v in record.metadata.items()})
        first = None
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            first = message.log_time if first is None else first
            w.rotate_if_due(elapsed_ns=message.log_time - first)
            assert schema is not None
            w.write_cdr(
                Topic(channel.topic, schema.name, ""),
                message.data,
                log_time_ns=message.log_time,
                publish_time_ns=message.publish_time,
                sequence=message.sequence,
            )
    return w.path


@pytest.fixture(scope="module")
def split_run(robot_run, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return split_copy(robot_run.recording, tmp_path_factory.mktemp("split") / "run.mcap", seconds=2)


def test_the_parts_read_as_the_whole(robot_run, split_run: Path) -> None:
    parts = sorted(split_run.parent.glob("run_*.mcap"))
    assert len(parts) == 3
    with Recording(robot_run.recording) as whole, Recording(split_run) as joined:
        assert {k: v.message_count for k, v in joined.topics.items()} == {
            k: v.message_count for k, v in whole.topics.items()
        }
        assert (joined.start_ns, joined.end_ns) == (whole.start_ns, whole.end_ns)
        ours = [(m.topic, m.log_time_ns, m.sequence) for m in joined.messages()]
        theirs = [(m.topic, m.log_time_ns, m.sequence) for m in whole.messages()]
        assert sorted(ours) == sorted(theirs)  # every message once
        assert [t for _, t, _ in ours] == sorted(t for _, t, _ in ours)  # in log-time order
        meta = joined.metadata()
        assert meta.pop(META_PART)["parts"] == [p.name for p in parts]
        assert meta == whole.metadata()
    with Recording(list(reversed(parts))) as listed:  # the parts as files, in any order
        assert listed.parts == parts


def test_info_takes_the_manifest_and_the_parts(robot_run, split_run: Path) -> None:
    whole = json.loads(lbds("info", str(robot_run.recording), "--json").stdout)
    for args in ([str(split_run)], sorted(str(p) for p in split_run.parent.glob("run_*.mcap"))):
        result = lbds("info", *args, "--json")
        assert result.returncode == 0, result.stderr
        info = json.loads(result.stdout)
        assert info["messages"] == whole["messages"] and len(info["parts"]) == 3
        assert info["topics"] == whole["topics"]
    table = lbds("info", str(split_run))
    assert table.returncode == 0 and "run_0002.mcap" in table.stdout


def test_sync_and_export_of_the_manifest_equal_those_of_the_whole(
    robot_run, split_run: Path, tmp_path: Path
) -> None:
    results = {}
    for name, recording in (("whole", robot_run.recording), ("parts", split_run)):
        sync = tmp_path / f"{name}.sync.json"
        done = lbds("sync", str(recording), "--out", str(sync))
        assert done.returncode == 0, done.stderr
        split = tmp_path / f"{name}.h5"
        done = lbds("export", str(recording), "--split", "SensoRHex", "--out", str(split),
                    "--sync", str(sync))  # fmt: skip
        assert done.returncode == 0, done.stderr
        results[name] = (json.loads(sync.read_text()), split)
    assert results["parts"][0]["clocks"] == results["whole"][0]["clocks"]
    assert results["parts"][0]["camera"] == results["whole"][0]["camera"]
    with h5py.File(results["whole"][1]) as a, h5py.File(results["parts"][1]) as b:
        (sa,) = a["sequences"].values()
        (sb,) = b["sequences"].values()
        assert sb.name.endswith("/run")  # named after the recording, not its manifest
        for key in ("frames/blurred", "frames/t_exposure", "psf/kernels"):
            np.testing.assert_array_equal(np.asarray(sa[key]), np.asarray(sb[key]), err_msg=key)


def test_export_finds_the_sync_result_beside_the_manifest(split_run: Path) -> None:
    from lbds.dataset.export.run import default_sync_path
    from lbds.tools.viewer.recording_source import sync_path_for

    assert default_sync_path(split_run) == split_run.with_name("run.sync.json")
    assert sync_path_for(split_run) == split_run.with_name("run.sync.json")


def test_the_viewer_opens_the_manifest(robot_run, split_run: Path) -> None:
    from lbds.tools.viewer.server import open_source

    whole, joined = open_source(robot_run.recording), open_source(split_run)
    try:
        a, b = whole.sequence(""), joined.sequence("")
        np.testing.assert_array_equal(a.exposure, b.exposure)
        frames = len(b.exposure)
        assert frames > 2
        for index in (0, frames // 2, frames - 1):
            np.testing.assert_array_equal(
                whole.image("", index, "blurred"), joined.image("", index, "blurred")
            )
    finally:
        whole.close()
        joined.close()


def _manifest_copy(split_run: Path, folder: Path) -> Path:
    for file in split_run.parent.glob("run*"):
        (folder / file.name).write_bytes(file.read_bytes())
    return folder / split_run.name


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        ("garbage", r"run\.parts\.json: not JSON .*give the \.parts\.json"),
        ("missing", r"run\.parts\.json: part 1 \(run_0001\.mcap\) is missing; put it back"),
        ("foreign", r"its parts belong to different recordings"),
        ("not-a-manifest", r"run\.parts\.json: not a recording-parts manifest"),
    ],
)
def test_bad_manifests_are_one_line(
    split_run: Path, tmp_path: Path, damage: str, message: str
) -> None:
    manifest = _manifest_copy(split_run, tmp_path)
    if damage == "garbage":
        manifest.write_text('{"format": "lbds split rec')
    elif damage == "missing":
        (tmp_path / "run_0001.mcap").unlink()
    elif damage == "foreign":
        document = json.loads(manifest.read_text())
        document["id"] = "someone else's"
        manifest.write_text(json.dumps(document))
    else:
        manifest.write_text(json.dumps({"clocks": {}}))
    with pytest.raises(RecordingError, match=message):
        Recording(manifest)
    for command in (
        ["info", str(manifest)],
        ["sync", str(manifest), "--out", str(tmp_path / "x.sync.json")],
    ):
        result = lbds(*command)
        assert result.returncode == 1
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("lbds: error: "), result.stderr


def test_recover_rewrites_every_part_of_a_manifest(split_run: Path, tmp_path: Path) -> None:
    manifest = _manifest_copy(split_run, tmp_path)
    last = tmp_path / "run_0002.mcap"
    last.write_bytes(last.read_bytes()[: last.stat().st_size * 2 // 3])  # a crash in part 2
    with pytest.raises(RecordingError, match=r"lbds recover .*run\.parts\.json` into a new file"):
        Recording(manifest)
    fixed = tmp_path / "fixed.parts.json"
    result = lbds("recover", str(manifest), "--out", str(fixed))
    assert result.returncode == 0, result.stderr
    assert sorted(p.name for p in tmp_path.glob("fixed_*.mcap")) == [
        "fixed_0000.mcap",
        "fixed_0001.mcap",
        "fixed_0002.mcap",
    ]
    with Recording(fixed) as recovered, Recording(split_run) as original:
        kept = recovered.topics["/fog"].message_count
        assert 0.75 * original.topics["/fog"].message_count < kept
        assert kept < original.topics["/fog"].message_count
    refused = lbds("recover", str(manifest), "--out", str(tmp_path / "fixed.mcap"))
    assert refused.returncode == 1 and ".json" in refused.stderr
