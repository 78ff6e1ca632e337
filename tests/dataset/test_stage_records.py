"""Typed records between the stages (issue 20): device descriptions found by topic, the one
rotation-source rule, the sync result's round trip and identity, the GX1's times from sync to
split. Real recordings of the virtual rig, never mocks."""

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest

from lbds.acquire.fog import FogDevice
from lbds.acquire.gx1 import Gx1Device
from lbds.dataset.camera_sync import synchronise
from lbds.dataset.export import export_split, load_sync
from lbds.dataset.sync_result import SyncResult
from lbds.dataset.sync_streams import angle_track, fit_sensor_clocks, rotation_source
from lbds.schemas import frame_spec
from lbds.schemas.errors import CalibrationMissing, InputError, SyncMismatch
from lbds.schemas.recording.reader import Recording
from lbds.schemas.recording.rig_devices import (
    FogDescription,
    Gx1Description,
    RigDevices,
)
from lbds.schemas.recording.rotation_source import choose_rotation_source
from lbds.schemas.recording.streams import read_sensor_streams
from lbds.schemas.topics import FOG, IMU, META_CALIBRATION, META_RIG, META_RUN


def _metadata(path: Path) -> dict[str, dict[str, Any]]:
    with Recording(path) as rec:
        return rec.metadata()


def _with_records(
    copy_recording: Callable[..., Path], source: Path, target: Path, **records: dict[str, Any]
) -> Path:
    """A copy of a recording whose named metadata records are replaced (JSON values)."""
    names = {"rig": META_RIG, "calibration": META_CALIBRATION}
    texts = {names[k]: {key: json.dumps(v) for key, v in r.items()} for k, r in records.items()}
    return copy_recording(source, target, metadata=texts)


def test_device_descriptions_round_trip_from_describe_and_the_virtual_rig(robot_run) -> None:
    for device, kind in (
        (FogDevice("gyro", {"port": "/dev/ttyUSB7"}), FogDescription),
        (Gx1Device("mems", {"port": "/dev/ttyUSB8"}), Gx1Description),
    ):
        record = json.loads(json.dumps(device.describe()))  # as the rig record stores it
        described = kind.from_json(record)
        assert described.to_json() == record  # the same keys, nothing lost or renamed
        assert described.topics == kind.TOPICS
    fog = FogDescription.from_json(FogDevice("gyro", {"port": "/dev/ttyUSB7"}).describe())
    assert (fog.spec, fog.frame_bytes, fog.rate_hz) == ("fog_vg941_3md", 17, 600.0)
    # the virtual rig writes the same descriptions
    rig = _metadata(robot_run.recording)[META_RIG]
    devices = RigDevices.from_record(rig)
    for topic in (FOG.name, IMU.name):
        name = devices.names[topic]
        assert devices.by_topic[topic].to_json() == rig["devices"][name]
    # a recording written before the descriptions: `frame_spec`, no topics
    old = {"backend": "simulated", "model": "Fizoptika VG941-3MD", "baud": 115200,
           "rate_hz": 600.0, "frame_spec": "fog_vg941_3md"}  # fmt: skip
    read = RigDevices.from_record({"devices": {"whatever": old}}).fog
    assert (read.spec, read.frame_bytes, read.baud) == ("fog_vg941_3md", 17, 115200)
    # a FOG that did not open at the start: its rig-file settings, the spec given inline
    inline = {"backend": "fog_vg941", "port": "/dev/ttyUSB7", "spec": frame_spec("fog_vg941_3md"),
              "not_open_at_start": "no such port"}  # fmt: skip
    assert RigDevices.from_record({"devices": {"g": inline}}).fog.frame_bytes == 17


def test_a_rig_whose_fog_is_called_gyro_syncs_as_one_called_fog(
    robot_run, tmp_path, rewrite_recording
) -> None:
    rig = _metadata(robot_run.recording)[META_RIG]
    renamed = {("gyro" if k == "fog" else "mems" if k == "imu" else k): v
               for k, v in rig["devices"].items()}  # fmt: skip
    for description in renamed.values():
        description.pop("topics", None)  # as an older recording: found by backend and model
    path = _with_records(
        rewrite_recording, robot_run.recording, tmp_path / "gyro.mcap", rig={"devices": renamed}
    )
    assert "fog" not in _metadata(path)[META_RIG]["devices"]
    ours, theirs = synchronise(robot_run.recording), synchronise(path)
    assert ours == theirs
    assert theirs.fits["fog"].offset_s == ours.fits["fog"].offset_s  # the FOG's baud was used


def test_sync_result_round_trips_and_names_what_it_was_made_of(
    robot_run, tmp_path, rewrite_recording
) -> None:
    result = synchronise(robot_run.recording)
    again = SyncResult.from_json(json.loads(json.dumps(result.to_json())))
    assert again == result
    assert again.recording_id.startswith("summary:") and len(again.calibration_hash) == 64
    assert not again.computed_during_export
    # a sync file of another recording is refused, in one line
    sync = tmp_path / "robot.sync.json"
    sync.write_text(json.dumps(result.to_json()))
    other = rewrite_recording(
        robot_run.recording,
        tmp_path / "cut.mcap",
        keep=lambda topic, seq: not (topic == FOG.name and seq % 7 == 0),
    )
    with pytest.raises(SyncMismatch, match="made of another recording") as caught:
        load_sync(other, sync)
    assert "\n" not in str(caught.value)
    with pytest.raises(SyncMismatch, match="made of another recording"):
        export_split([other], split="SensoRHex", out=tmp_path / "x.h5", sync_paths=[sync])
    # … and so is one made with another calibration
    rotated = tmp_path / "rig-calibration.yaml"
    record = _metadata(robot_run.recording)[META_CALIBRATION]
    flip = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    rotated.write_text(json.dumps({"R_camera_fog": (flip @ record["R_camera_fog"]).tolist()}))
    with pytest.raises(SyncMismatch, match="another calibration"):
        load_sync(robot_run.recording, sync, calibration_files=[rotated])
    assert SyncResult.from_json(load_sync(robot_run.recording, sync)) == result
    # a sync file written before format 2 (no identity, no hash, the fits' figures only) reads
    old = result.to_json()
    for key in ("format_version", "recording_id", "calibration_hash", "computed_during_export"):
        del old[key]
    for fit in old["quality"]["fits"].values():
        for key in ("rate", "offset_s", "span_s", "support"):
            del fit[key]
    sync.write_text(json.dumps(old))
    loaded = SyncResult.from_json(load_sync(other, sync))  # not checked: said in its notes
    assert loaded.clocks == result.clocks and loaded.recording_id == ""
    assert any("which recording it was made of; not checked" in n for n in loaded.notes)


def test_a_gx1_only_recording_syncs_and_exports_with_the_times_the_sync_used(
    robot_run, tmp_path, rewrite_recording
) -> None:
    path = rewrite_recording(
        robot_run.recording, tmp_path / "gx1.mcap", keep=lambda topic, _seq: topic != FOG.name
    )
    out = export_split([path], split="SensoRHex", out=tmp_path / "gx1.h5")  # sync computed
    assert out.sequences["gx1"] > 50
    with h5py.File(out.path) as split:
        sequence = split["sequences/gx1"]
        t_split = sequence["motion/imu/t"][()]
        sync = json.loads(sequence["sync"].attrs["clocks"])
        assert "fog" not in sequence["motion"]
        assert bool(sequence["sync"].attrs["computed_during_export"])
    # the times the sync gave the GX1's samples, as it aligned the images with them
    result = synchronise(path)
    assert result.rotation_source == IMU.name
    assert sync["imu"] == result.clocks["imu"].to_json()
    with Recording(path) as rec:
        origin = int(rec.metadata()[META_RUN]["time_origin_ns"])
        source = rotation_source(path, rec, None)
        streams = read_sensor_streams(rec)
    assert source is not None
    fits = fit_sensor_clocks(streams, origin, [])
    calibration = _metadata(path)[META_CALIBRATION]
    track = angle_track(path, source, streams, fits, calibration, origin)
    used = track.t_s[(track.t_s >= t_split[0]) & (track.t_s <= t_split[-1])]
    np.testing.assert_array_equal(t_split, used)
    # half a tick after the stamps (the GX1 correction), not the stamps' own clock
    assert streams.gx1 is not None
    late = fits["imu"].host_time(streams.gx1.sample_s) - fits["imu"].host_time(streams.gx1.clock_s)
    np.testing.assert_allclose(late, 0.5 * streams.gx1.tick_s, rtol=1e-4)


def test_export_refuses_a_missing_gyro_rotation_as_sync_does(
    robot_run, tmp_path, rewrite_recording
) -> None:
    record = dict(_metadata(robot_run.recording)[META_CALIBRATION])
    del record["R_camera_fog"]
    path = _with_records(
        rewrite_recording, robot_run.recording, tmp_path / "norot.mcap", calibration=record
    )
    sync = tmp_path / "norot.sync.json"
    document = synchronise(robot_run.recording).to_json()
    del document["calibration_hash"]  # as a sync file written before they said: not checked
    sync.write_text(json.dumps(document))
    with pytest.raises(Exception, match="R_camera_fog") as in_sync:
        synchronise(path)
    with pytest.raises(CalibrationMissing, match="R_camera_fog"):
        export_split([path], split="SensoRHex", out=tmp_path / "x.h5", sync_paths=[sync])
    assert "\n" not in str(in_sync.value)


def test_the_rotation_source_rule_refuses_to_guess_between_imu_topics(robot_run) -> None:
    with Recording(robot_run.recording) as rec:
        topics = dict(rec.topics)
    assert choose_rotation_source(topics).topic == FOG.name
    without = {k: v for k, v in topics.items() if k not in (FOG.name, IMU.name)}
    assert choose_rotation_source(without) is None
    imu = type(topics[IMU.name])
    two = {**without, "/a/imu": imu("/a/imu", "sensor_msgs/msg/Imu", 10),
           "/b/imu": imu("/b/imu", "sensor_msgs/msg/Imu", 10)}  # fmt: skip
    with pytest.raises(InputError, match=r"several sensor_msgs/msg/Imu topics \(/a/imu, /b/imu\)"):
        choose_rotation_source(two)
    assert choose_rotation_source(two, topic="/b/imu").stream == "b_imu"
    one = {**without, "/a/imu": two["/a/imu"]}
    assert choose_rotation_source(one).topic == "/a/imu"
