"""docs/examples/: the plain-h5py reader and the PyTorch Dataset run on a split lbds wrote."""

import importlib.util
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

from lbds.dataset.split import open_split
from lbds.dataset.split_writer import SplitWriter

EXAMPLES = Path(__file__).resolve().parents[2] / "docs" / "examples"
H, W = 40, 56


def _example(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def split_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two sequences: a rail one with sharp references (4 frames), a robot one without (3)."""
    path = tmp_path_factory.mktemp("examples") / "Sp05.h5"
    rng = np.random.default_rng(7)
    with SplitWriter(path, split="Sp05", source="simulated", description="examples") as writer:
        writer.write_calibration(
            camera_matrix=[[90.0, 0, W / 2], [0, 91.0, H / 2], [0, 0, 1]],
            distortion=np.zeros(5),
            image_size=(W, H),
            R_camera_fog=np.eye(3),
            R_camera_imu=np.eye(3),
            R_camera_body=np.diag([1.0, -1.0, -1.0]),
        )
        for name, n, sharp in (("rail", 4, True), ("robot", 3, False)):
            counts = rng.integers(1, 5, size=n)
            kernels = rng.random((n, 2, 2, 7, 7)).astype(np.float32)
            kernels /= kernels.sum(axis=(-2, -1), keepdims=True)
            start = 1.0 + 0.2 * np.arange(n)
            fields = {
                "attrs": {"scene": "checkerboard", "speed": 0.05, "exposure": 0.1,
                          "frame_rate": 5.0, "source_recording": f"{name}.mcap",
                          "source_checksum": "cd" * 32},
                "blurred": rng.integers(0, 256, size=(n, H, W), dtype=np.uint8),
                "t_exposure": np.stack([start, start + 0.1], axis=1),
                "blur_px": rng.random(n) * 20,
                "blur_estimate_px": rng.random(n) * 20,
                "kernels": kernels,
                "centers": np.stack(np.meshgrid([14.0, 42.0], [10.0, 30.0]), axis=-1),
                "corners_points": rng.random((int(counts.sum()), 2)) * [W, H],
                "corners_offsets": np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
                "motion": {"fog": {"t": np.arange(0.5, 2.5, 0.01),
                                   "angle": rng.random((200, 3))}},
                "sync_attrs": {"residual_ms": 0.1},
            }  # fmt: skip
            if sharp:
                fields["sharp"] = rng.integers(0, 256, size=(n, H, W), dtype=np.uint8)
            writer.add_sequence(name, **fields)
    return path


def test_plain_h5py_reader_gives_what_the_loader_gives(split_file: Path) -> None:
    reader = _example("read_split_h5py")
    read = list(reader.frames(str(split_file)))
    with open_split(split_file) as split:
        loaded = [frame for seq in split for frame in seq]
    assert len(read) == len(loaded) == 7
    for plain, frame in zip(read, loaded, strict=True):
        assert (plain["sequence"], plain["index"]) == (frame.sequence, frame.index)
        np.testing.assert_array_equal(plain["blurred"], frame.blurred)
        np.testing.assert_array_equal(plain["psf"], frame.psf)
        np.testing.assert_array_equal(plain["corners"], frame.corners)
        np.testing.assert_array_equal(plain["t_exposure"], frame.t_exposure)
        assert (plain["sharp"] is None) == (frame.sharp is None)
    # and as a script, importing nothing of lbds
    done = subprocess.run(
        [sys.executable, "-c", "import runpy, sys; sys.argv = sys.argv[1:]; "
         "runpy.run_path(sys.argv[0], run_name='__main__'); "
         "assert not any(m.startswith('lbds') for m in sys.modules), 'lbds was imported'",
         str(EXAMPLES / "read_split_h5py.py"), str(split_file)],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "sequence rail: 4 frames, sharp references: yes" in done.stdout
    assert "sequence robot: 3 frames, sharp references: no" in done.stdout
    assert "camera: fx 90.0 fy 91.0" in done.stdout


def test_torch_dataset_batches_a_split(split_file: Path) -> None:
    torch = pytest.importorskip("torch")
    example = _example("torch_dataset")
    data = example.SplitDataset(str(split_file))
    assert len(data) == 7
    item = data[5]
    assert item["sequence"] == "robot" and item["index"] == 1 and "sharp" not in item
    assert item["blurred"].shape == (1, H, W) and float(item["blurred"].max()) <= 1.0
    loader = torch.utils.data.DataLoader(data, batch_size=2, collate_fn=example.collate)
    batch = next(iter(loader))
    assert batch["blurred"].shape == (2, 1, H, W) and batch["psf"].shape == (2, 2, 2, 7, 7)
    assert batch["sharp"].shape == (2, 1, H, W) and len(batch["corners"]) == 2
