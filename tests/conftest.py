"""Recordings of the virtual rig shared by the tests (simulated once per session)."""

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from lbds.dataset.virtual_rig.scenarios import scenario
from lbds.dataset.virtual_rig.simulate import simulate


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
