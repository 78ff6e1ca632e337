"""``lbds export`` on a pool of workers writes the serial export's file: every dataset's bytes and
every attribute but the file's creation time."""

from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest

from lbds.acquire.virtual_rig.scenarios import scenario
from lbds.acquire.virtual_rig.simulate import simulate
from lbds.dataset.export import export_split
from lbds.dataset.export.batches import BATCH_FRAMES
from lbds.schemas.errors import ConfigError


def _contents(path: Path) -> dict[str, Any]:
    """Every group's and dataset's attributes and every dataset's dtype, shape and bytes."""
    out: dict[str, Any] = {}
    with h5py.File(path, "r") as f:

        def visit(name: str, node: h5py.Group | h5py.Dataset) -> None:
            attrs = {key: np.asarray(value).tobytes() for key, value in node.attrs.items()}
            if name == "/":
                attrs.pop("created")
            if isinstance(node, h5py.Dataset):
                out[name] = (node.dtype.str, node.shape, np.asarray(node[()]).tobytes(), attrs)
            else:
                out[name] = attrs

        visit("/", f)
        f.visititems(visit)
    return out


@pytest.fixture(scope="module")
def short_robot_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """2 s of SensoRHex at 22 cm/s at 1024×768: a batch and a part of one."""
    run = scenario("sensorhex-22", duration_s=2.0, camera_mode="1024x768")
    return simulate(run, out=tmp_path_factory.mktemp("short") / "run.mcap", seed=5).recording


def test_robot_export_on_two_workers_is_the_serial_one(short_robot_run: Path, tmp_path) -> None:
    serial = export_split(
        [short_robot_run], split="SensoRHex", out=tmp_path / "serial.h5", workers=1
    )
    pooled = export_split(
        [short_robot_run], split="SensoRHex", out=tmp_path / "pooled.h5", workers=2
    )
    (frames,) = serial.sequences.values()
    assert pooled.sequences == serial.sequences and BATCH_FRAMES < frames < 2 * BATCH_FRAMES
    contents = _contents(tmp_path / "serial.h5")
    assert _contents(tmp_path / "pooled.h5") == contents
    (name,) = serial.sequences
    with h5py.File(tmp_path / "serial.h5", "r") as f:
        estimates = f["sequences"][name]["frames/blur_estimate_px"][()]
        assert f["sequences"][name]["frames/sharp"].shape[0] == frames
    assert estimates.shape == (frames,) and np.isfinite(estimates).sum() >= BATCH_FRAMES


def test_rail_export_on_two_workers_is_the_serial_one(rail_run, tmp_path) -> None:
    for workers in (1, 2):
        export_split(
            [rail_run.recording], split="Sp05", out=tmp_path / f"{workers}.h5", workers=workers
        )
    assert _contents(tmp_path / "2.h5") == _contents(tmp_path / "1.h5")


def test_no_workers_is_refused(short_robot_run: Path, tmp_path) -> None:
    with pytest.raises(ConfigError, match="workers=0: give 1 or more"):
        export_split([short_robot_run], split="SensoRHex", out=tmp_path / "s.h5", workers=0)
    assert not list(tmp_path.iterdir())
