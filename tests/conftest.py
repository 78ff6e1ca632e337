"""Recordings of the virtual rig shared by the tests (simulated once per session)."""

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from lbds.acquire.virtual_rig.scenarios import scenario
from lbds.acquire.virtual_rig.simulate import simulate


@pytest.fixture(scope="session", autouse=True)
def detections_cache(tmp_path_factory: pytest.TempPathFactory) -> None:
    """The calibration's detections cache in a folder of the session, not in ~/.cache."""
    import os

    os.environ["LBDS_CACHE_DIR"] = str(tmp_path_factory.mktemp("lbds-cache"))


@pytest.fixture(scope="session")
def rail_split(rail_run: "SimulatedRun", tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The Sp05 rail set exported: 15 frames of 50 px blur with their sharp references."""
    from lbds.dataset.export import export_split

    out = tmp_path_factory.mktemp("split") / "Sp05.h5"
    export_split([rail_run.recording], split="Sp05", out=out)
    return out


@dataclass(frozen=True)
class SimulatedRun:
    recording: Path
    truth: dict[str, Any]
    arrays: dict[str, np.ndarray]


def _simulate(directory: Path, name: str, *, seed: int, **options: Any) -> SimulatedRun:
    result = simulate(scenario(name, **options), out=directory / f"{name}.mcap", seed=seed)
    truth = json.loads(result.truth.read_text())
    with np.load(result.truth.with_name(truth["arrays"])) as npz:
        arrays = {key: npz[key] for key in npz.files}
    return SimulatedRun(result.recording, truth, arrays)


@pytest.fixture(scope="session")
def robot_run(tmp_path_factory: pytest.TempPathFactory) -> SimulatedRun:
    """6 s of SensoRHex at 8 cm/s, the calmest walk (its noise is easiest to see)."""
    return _simulate(tmp_path_factory.mktemp("robot"), "sensorhex-08", seed=3, duration_s=6.0)


@pytest.fixture(scope="session")
def rail_run(tmp_path_factory: pytest.TempPathFactory) -> SimulatedRun:
    """The Sp05 rail set on the checkerboard."""
    return _simulate(tmp_path_factory.mktemp("rail"), "Sp05", seed=2, scene="checkerboard")


def copy_recording(
    source: Path,
    target: Path,
    *,
    metadata: dict[str, dict[str, str]] | None = None,
    keep: Callable[[str, int], bool] | None = None,
    payload: Callable[[str, bytes], bytes] | None = None,
) -> Path:
    """A copy of a recording with some of it changed, written with mcap's own writer (raw CDR).

    Args:
        metadata: records to replace, name → {key: raw text} (the text need not be JSON).
        keep: ``keep(topic, sequence)``; False drops the message.
        payload: ``payload(topic, cdr_bytes)`` → the bytes to store instead.
    """
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    with source.open("rb") as src, target.open("wb") as dst:
        reader = make_reader(src)
        writer = Writer(dst, compression=CompressionType.ZSTD)
        writer.start(profile="ros2", library="lbds tests")
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for record in reader.iter_metadata():
            writer.add_metadata(record.name, (metadata or {}).get(record.name, record.metadata))
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if schema is not None and schema.id not in schemas:
                schemas[schema.id] = writer.register_schema(
                    schema.name, schema.encoding, schema.data
                )
            if channel.id not in channels:
                channels[channel.id] = writer.register_channel(
                    channel.topic, channel.message_encoding, schemas.get(channel.schema_id, 0)
                )
            if keep is not None and not keep(channel.topic, message.sequence):
                continue
            data = message.data if payload is None else payload(channel.topic, message.data)
            writer.add_message(
                channels[channel.id], message.log_time, data, message.publish_time, message.sequence
            )
        writer.finish()
    return target


@pytest.fixture
def rewrite_recording() -> Callable[..., Path]:
    """:func:`copy_recording`, for tests that make damaged or altered recordings."""
    return copy_recording
