"""Timing models (issue 19 item 1): no gyro refuses unless a model is named; the model chosen is
in the sync result and the split; ``--exposure-start-offset`` moves every window in every model.

The recordings are the session's ``robot_run`` (6 s of sensorhex-08) and a copy of its first 3 s
without ``/fog`` and ``/imu/raw`` (every other message's bytes kept), so no gyro at all.
"""

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from lbds.dataset.camera_sync import SyncResult, synchronise
from lbds.dataset.export import export_split
from lbds.dataset.timeline import read_timeline
from lbds.dataset.validate import validate_split
from lbds.schemas.errors import RecordingError

LBDS = str(Path(sys.executable).with_name("lbds"))
#: The offset the tests move the exposures by: not a multiple of anything in the recording.
OFFSET_S = 0.0123


def _lbds(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [LBDS, *map(str, args)], capture_output=True, text=True, timeout=600, check=False
    )


@pytest.fixture(scope="module")
def no_gyro(robot_run: Any, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The robot run's first 3 s without its FOG and 3DM-GX1 (their channels gone too), the
    rest copied message by message with mcap's own reader and writer (raw CDR)."""
    origin = robot_run.truth["time_origin_ns"]
    out = tmp_path_factory.mktemp("timing") / "nogyro.mcap"
    with robot_run.recording.open("rb") as f_in, out.open("wb") as f_out:
        reader = make_reader(f_in)
        writer = Writer(f_out, compression=CompressionType.ZSTD)
        writer.start(profile="ros2", library="lbds tests")
        for record in reader.iter_metadata():
            writer.add_metadata(record.name, dict(record.metadata))
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            if channel.topic in ("/fog", "/imu/raw") or message.log_time - origin >= 3e9:
                continue
            if schema is not None and schema.id not in schemas:
                schemas[schema.id] = writer.register_schema(
                    schema.name, schema.encoding, schema.data
                )
            if channel.id not in channels:
                channels[channel.id] = writer.register_channel(
                    channel.topic, channel.message_encoding, schemas.get(channel.schema_id, 0)
                )
            writer.add_message(
                channels[channel.id], message.log_time, message.data, message.publish_time,
                message.sequence,
            )  # fmt: skip
        writer.finish()
    return out


def _windows(path: Path, result: SyncResult) -> np.ndarray:
    return read_timeline(path, result.to_json()).frames.t_exposure


def test_no_gyro_refuses_unless_a_timing_model_is_named(no_gyro: Path) -> None:
    with pytest.raises(RecordingError) as caught:
        synchronise(no_gyro)
    assert str(caught.value) == (
        f"{no_gyro}: no gyro (no /fog, /imu/raw or sensor_msgs/msg/Imu topic) to time the "
        "camera's exposures against; choose a timing model: envelope (each exposure ends as its "
        "frame arrives) or stamp (each exposure starts at its frame's stamp)"
    )
    assert caught.value.remedy == "timing"


@pytest.mark.parametrize("model", ["envelope", "stamp"])
def test_a_named_model_is_in_the_result_and_the_offset_moves_every_window(
    no_gyro: Path, model: str
) -> None:
    plain = synchronise(no_gyro, timing=model)
    moved = synchronise(no_gyro, timing=model, exposure_start_offset_s=OFFSET_S)
    for result in (plain, moved):
        assert result.timing_model == model and result.shift is None
        assert any(note.startswith(f"timing model {model}: ") for note in result.notes)
        document = result.to_json()
        assert document["timing_model"] == model
        assert SyncResult.from_json(json.loads(json.dumps(document))) == result
    before, after = _windows(no_gyro, plain), _windows(no_gyro, moved)
    assert before.shape == after.shape and before.shape[0] > 30
    np.testing.assert_allclose(after - before, OFFSET_S, rtol=0, atol=1e-9)
    assert moved.camera_exposure_start_offset_s == pytest.approx(
        plain.camera_exposure_start_offset_s + OFFSET_S, abs=1e-12
    )


def test_stamp_and_envelope_differ_by_the_exposure_and_the_latency(no_gyro: Path) -> None:
    """The virtual rig's camera stamps are its own clock: the stamp model maps them by the
    receive envelope, so a frame's stamp is its arrival; the envelope model ends the exposure
    there. Their starts differ by the exposure."""
    stamp = synchronise(no_gyro, timing="stamp")
    envelope = synchronise(no_gyro, timing="envelope")
    difference = _windows(no_gyro, stamp) - _windows(no_gyro, envelope)
    np.testing.assert_allclose(difference[:, 0], stamp.exposure_s, rtol=0, atol=1e-9)


def test_a_gyro_sync_says_so_and_old_files_read_as_what_they_were(robot_run: Any) -> None:
    stamp = synchronise(robot_run.recording, timing="stamp")
    assert stamp.timing_model == "stamp" and stamp.shift is None
    assert "timing model stamp as chosen: the images were not aligned with /fog" in stamp.notes
    document = stamp.to_json()
    del document["timing_model"]  # a file from before the field: no shift, so the envelope
    assert SyncResult.from_json(document).timing_model == "envelope"


def test_lbds_sync_without_a_gyro_exits_1_naming_the_models(no_gyro: Path, tmp_path: Path) -> None:
    out = tmp_path / "s.json"
    result = _lbds("sync", no_gyro, "--out", out)
    assert result.returncode == 1, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("lbds: error: "), result.stderr
    for words in ("no gyro", "envelope", "stamp", "with --timing envelope or --timing stamp"):
        assert words in lines[0]
    assert not out.exists()


def test_lbds_sync_plot_without_curves_warns_and_exits_0(no_gyro: Path, tmp_path: Path) -> None:
    out, plot = tmp_path / "s.json", tmp_path / "s.png"
    result = _lbds("sync", no_gyro, "--out", out, "--timing", "stamp", "--plot", plot)
    assert result.returncode == 0, result.stderr
    assert "warning: --plot" in result.stderr and "no image/gyro curves" in result.stderr
    assert not plot.exists()
    assert json.loads(out.read_text())["timing_model"] == "stamp"
    assert "timing model: stamp" in result.stdout


def test_exported_windows_move_by_the_offset_and_the_split_says_the_model(
    robot_run: Any, tmp_path: Path
) -> None:
    """With a gyro present and ``stamp`` chosen: a user's split name, the model in the split,
    every exported window moved by exactly the offset."""
    splits = []
    for offset in (0.0, OFFSET_S):
        result = synchronise(robot_run.recording, timing="stamp", exposure_start_offset_s=offset)
        sync = tmp_path / f"sync-{offset}.json"
        sync.write_text(json.dumps(result.to_json()))
        out = tmp_path / f"V101-{offset}.h5"
        export_split([robot_run.recording], split="V101", out=out, grid=(1, 1), sync_paths=[sync])
        assert validate_split(out) == []
        splits.append(out)
    with h5py.File(splits[0]) as plain, h5py.File(splits[1]) as moved:
        assert plain.attrs["split"] == "V101" and plain.attrs["source"] == "simulated"
        (name,) = plain["sequences"]
        for split in (plain, moved):
            assert split[f"sequences/{name}"].attrs["timing_model"] == "stamp"
        before = plain[f"sequences/{name}/frames/t_exposure"][()]
        after = moved[f"sequences/{name}/frames/t_exposure"][()]
    assert before.shape == after.shape and before.shape[0] > 30
    np.testing.assert_allclose(after - before, OFFSET_S, rtol=0, atol=1e-9)
