"""Benchmark splits (HDF5): writer, plain-h5py reading, loader, validator."""

import errno
import json
import multiprocessing
import operator
import os
import pickle
import subprocess
import sys
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest

from lbds.dataset.split import Frame, open_split
from lbds.dataset.split_writer import SplitWriter
from lbds.dataset.validate import validate_split
from lbds.schemas import SCHEMA_DIR
from lbds.schemas.errors import OutputError, SplitError

H, W, GY, GX, KH, KW = 48, 64, 2, 3, 9, 9
SEQUENCES = {"rail-a": 5, "rail-b": 3}


def _kernels(rng: np.random.Generator, n: int) -> np.ndarray:
    k = rng.random((n, GY, GX, KH, KW))
    return (k / k.sum(axis=(-2, -1), keepdims=True)).astype(np.float32)


def _sequence(seed: int, n: int) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    counts = rng.integers(0, 6, size=n)
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    start = 10.0 + 0.5 * np.arange(n)
    fog_t = np.arange(9.0, 14.0, 1 / 600)
    imu_t = np.arange(9.0, 14.0, 1 / 76.3)
    return {
        "attrs": {
            "scene": "checkerboard",
            "speed": 0.05,
            "exposure": 0.1,
            "frame_rate": 2.0,
            "source_recording": f"seq{seed}.mcap",
            "source_checksum": "ab" * 32,
        },
        "blurred": rng.integers(0, 256, size=(n, H, W), dtype=np.uint8),
        "sharp": rng.integers(0, 256, size=(n, H, W), dtype=np.uint8),
        "t_exposure": np.stack([start, start + 0.1], axis=1),
        "blur_px": rng.random(n) * 50,
        "blur_estimate_px": rng.random(n) * 50,
        "kernels": _kernels(rng, n),
        "centers": np.stack(np.meshgrid([10.7, 32.0, 53.3], [12.0, 36.0]), axis=-1),
        "corners_points": rng.random((int(offsets[-1]), 2)) * [W, H],
        "corners_offsets": offsets,
        "motion": {
            "fog": {"t": fog_t, "angle": rng.random((len(fog_t), 3))},
            "imu": {
                "t": imu_t,
                "gyro": rng.random((len(imu_t), 3)),
                "ticks": np.arange(len(imu_t)),
            },
        },
        "sync_attrs": {"clock_fog": {"rate": 1.0, "offset": 0.01}, "residual_ms": 0.2},
    }


def _calibration() -> dict[str, Any]:
    return {
        "camera_matrix": [[100.0, 0, W / 2], [0, 100.0, H / 2], [0, 0, 1]],
        "distortion": np.zeros(5),
        "image_size": (W, H),
        "R_camera_fog": [[0, 0, 1.0], [0, 1, 0], [-1, 0, 0]],
        "R_camera_imu": np.eye(3),
        "R_camera_body": np.diag([1.0, -1, -1]),
    }


@pytest.fixture(scope="module")
def data() -> dict[str, dict[str, Any]]:
    return {name: _sequence(seed, n) for seed, (name, n) in enumerate(SEQUENCES.items())}


def _write(path: Path, data: dict[str, dict[str, Any]], *, iterators: bool = False) -> list[Any]:
    calls: list[Any] = []
    with SplitWriter(path, split="Sp05", source="simulated", description="test split") as writer:
        writer.write_calibration(**_calibration())
        for name, seq in data.items():
            seq = dict(seq)
            if iterators:  # a generator: the writer must stream it
                seq["blurred"] = (frame for frame in seq["blurred"])
                seq["kernels"] = iter(list(seq["kernels"]))
            writer.add_sequence(name, **seq, progress=lambda d, t: calls.append((d, t)))
    return calls


@pytest.fixture(scope="module")
def split_file(tmp_path_factory: pytest.TempPathFactory, data: dict[str, Any]) -> Path:
    path = tmp_path_factory.mktemp("split") / "Sp05.h5"
    _write(path, data)
    return path


def _copy(src: Path, dst: Path) -> Path:
    dst.write_bytes(src.read_bytes())
    return dst


def test_written_split_is_valid(split_file: Path) -> None:
    assert validate_split(split_file) == []


def test_writer_streams_iterators_and_reports_progress(tmp_path: Path, data: Any) -> None:
    path = tmp_path / "it.h5"
    calls = _write(path, data, iterators=True)
    assert calls == [(i, 5) for i in range(1, 6)] + [(i, 3) for i in range(1, 4)]
    assert validate_split(path) == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ["it.h5"]  # no temporary file left
    with h5py.File(path) as f:
        np.testing.assert_array_equal(
            f["sequences/rail-a/frames/blurred"][()], data["rail-a"]["blurred"]
        )


def test_plain_h5py_reads_frames_and_kernels(split_file: Path, data: Any) -> None:
    # Exactly what the README shows: h5py alone, no lbds.
    with h5py.File(split_file, "r") as f:
        assert f.attrs["format"] == "lbds-split"
        assert list(f["sequences"]) == ["rail-a", "rail-b"]
        seq = f["sequences/rail-a"]
        blurred = seq["frames/blurred"][2]  # (H, W) uint8, one frame
        kernels = seq["psf/kernels"][2]  # (Gy, Gx, kh, kw) float32
        lo, hi = seq["corners/offsets"][2:4]
        corners = seq["corners/points"][lo:hi]
        np.testing.assert_array_equal(blurred, data["rail-a"]["blurred"][2])
        np.testing.assert_array_equal(kernels, data["rail-a"]["kernels"][2])
        np.testing.assert_array_equal(seq["frames/blurred"][()], data["rail-a"]["blurred"])
        np.testing.assert_array_equal(seq["psf/kernels"][()], data["rail-a"]["kernels"])
        np.testing.assert_allclose(corners, data["rail-a"]["corners_points"][lo:hi], rtol=0, atol=0)
        assert seq.attrs["speed"] == 0.05
        assert json.loads(seq["sync"].attrs["clock_fog"]) == {"rate": 1.0, "offset": 0.01}


def test_chunks_and_filters(split_file: Path) -> None:
    with h5py.File(split_file, "r") as f:
        for name in ("frames/blurred", "frames/sharp", "psf/kernels"):
            ds = f[f"sequences/rail-b/{name}"]
            assert ds.chunks == (1, *ds.shape[1:])
            assert ds.compression == "gzip"
            assert ds.compression_opts == 4
            assert ds.shuffle
        assert f.attrs["source"] == "simulated"
        assert f.attrs["created"].endswith("Z")


def test_loader_frames(split_file: Path, data: Any) -> None:
    with open_split(split_file) as split:
        assert len(split) == 2
        assert list(split.sequences) == ["rail-a", "rail-b"]
        assert split.attrs["split"] == "Sp05"
        np.testing.assert_array_equal(split.calibration["image_size"], [W, H])
        seq = split.sequences["rail-a"]
        src = data["rail-a"]
        assert len(seq) == 5
        assert seq.attrs["scene"] == "checkerboard"
        assert seq.sync["clock_fog"]["offset"] == 0.01
        for i in (0, 3, -1):
            frame = seq[i]
            j = i % 5
            assert isinstance(frame, Frame) and frame.index == j
            np.testing.assert_array_equal(frame.blurred, src["blurred"][j])
            assert frame.sharp is not None
            np.testing.assert_array_equal(frame.sharp, src["sharp"][j])
            np.testing.assert_array_equal(frame.psf, src["kernels"][j])
            assert frame.psf.shape == (GY, GX, KH, KW)
            lo, hi = src["corners_offsets"][j : j + 2]
            np.testing.assert_array_equal(frame.corners, src["corners_points"][lo:hi])
            assert frame.blur_px == pytest.approx(src["blur_px"][j])
            start, end = src["t_exposure"][j]
            fog = src["motion"]["fog"]
            inside = (fog["t"] >= start) & (fog["t"] <= end)
            assert 50 <= inside.sum() <= 70
            np.testing.assert_array_equal(frame.motion["fog"]["t"], fog["t"][inside])
            np.testing.assert_array_equal(frame.motion["fog"]["angle"], fog["angle"][inside])
            imu_inside = (src["motion"]["imu"]["t"] >= start) & (src["motion"]["imu"]["t"] <= end)
            np.testing.assert_array_equal(
                frame.motion["imu"]["ticks"], src["motion"]["imu"]["ticks"][imu_inside]
            )
        window = seq[1:4]
        assert [f.index for f in window] == [1, 2, 3]
        assert [f.index for f in seq] == [0, 1, 2, 3, 4]
        with pytest.raises(IndexError):
            seq[5]


def test_pickled_sequence_reads(split_file: Path, data: Any) -> None:
    with open_split(split_file) as split:
        seq = split.sequences["rail-b"]
        seq[0]  # opens the file in this process
        copy = pickle.loads(pickle.dumps(seq))
        whole = pickle.loads(pickle.dumps(split))
    np.testing.assert_array_equal(copy[2].blurred, data["rail-b"]["blurred"][2])
    np.testing.assert_array_equal(copy[2].psf, data["rail-b"]["kernels"][2])
    assert len(whole.sequences["rail-a"]) == 5


def test_open_split_errors(tmp_path: Path) -> None:
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"not hdf5 at all" * 10)
    with pytest.raises(SplitError, match=r"bad\.h5: not a readable HDF5"):
        open_split(bad)
    with pytest.raises(SplitError, match="no such file"):
        open_split(tmp_path / "missing.h5")


def test_validate_missing_dataset(tmp_path: Path, split_file: Path) -> None:
    path = _copy(split_file, tmp_path / "a.h5")
    with h5py.File(path, "a") as f:
        del f["sequences/rail-b/frames/blur_px"]
    problems = validate_split(path)
    assert len(problems) == 1
    assert problems[0].path == "/sequences/rail-b/frames/blur_px"
    assert "missing dataset" in str(problems[0])


def test_validate_bad_kernel(tmp_path: Path, split_file: Path) -> None:
    path = _copy(split_file, tmp_path / "b.h5")
    with h5py.File(path, "a") as f:
        ds = f["sequences/rail-a/psf/kernels"]
        k = ds[3]
        k[1, 2] *= 1.1
        ds[3] = k
    problems = validate_split(path)
    assert len(problems) == 1
    text = str(problems[0])
    assert text.startswith("/sequences/rail-a/psf/kernels:")
    assert "sequence rail-a frame 3: kernel (1, 2) sums to 1.1" in text


def test_validate_not_hdf5(tmp_path: Path, split_file: Path) -> None:
    path = tmp_path / "c.h5"
    path.write_bytes(b"\x89HDF\r\n" + b"\0" * 100)
    truncated = tmp_path / "t.h5"
    truncated.write_bytes(split_file.read_bytes()[:5000])
    for bad in (path, truncated):
        problems = validate_split(bad)
        assert len(problems) == 1
        assert problems[0].path == str(bad)
        assert "not a readable HDF5 file" in problems[0].message


def test_validate_lzf(tmp_path: Path, split_file: Path) -> None:
    path = _copy(split_file, tmp_path / "d.h5")
    with h5py.File(path, "a") as f:
        motion = f["sequences/rail-a/motion/fog"]
        angle = motion["angle"][()]
        del motion["angle"]
        motion.create_dataset("angle", data=angle, compression="lzf")
    problems = validate_split(path)
    assert [p.path for p in problems] == ["/sequences/rail-a/motion/fog/angle"]
    assert "lzf" in problems[0].message


def test_validate_shapes_attrs_and_extras(tmp_path: Path, split_file: Path) -> None:
    path = _copy(split_file, tmp_path / "e.h5")
    with h5py.File(path, "a") as f:
        seq = f["sequences/rail-a"]
        del seq["frames/blur_estimate_px"]
        seq["frames"].create_dataset("blur_estimate_px", data=np.zeros(4))
        del seq.attrs["exposure"]
        seq.attrs["speed"] = "fast"
        seq["frames"].create_dataset("extra", data=np.zeros(3))
        offsets = seq["corners/offsets"]
        offsets[-1] = offsets[-1] + 1
        f.attrs["source"] = "invented"
    messages = [str(p) for p in validate_split(path)]
    joined = "\n".join(messages)
    assert "/: attribute source is 'invented'" in joined
    assert "/sequences/rail-a: missing attribute exposure" in joined
    assert "/sequences/rail-a: attribute speed is str, want float" in joined
    assert "/sequences/rail-a/frames/blur_estimate_px: shape (4,)" in joined
    assert "N = 5 (from /sequences/rail-a/frames/blurred)" in joined
    assert "/sequences/rail-a/frames/extra: unexpected member" in joined
    assert "/sequences/rail-a/corners/offsets: starts at 0 and ends at" in joined
    assert all("\n" not in m for m in messages)


def test_writer_rejects_bad_input(tmp_path: Path, data: Any) -> None:
    seq = dict(data["rail-a"])
    kernels = seq["kernels"].copy()
    kernels[2, 0, 1] *= 2
    seq["kernels"] = kernels
    path = tmp_path / "w.h5"
    writer = SplitWriter(path, split="x", source="simulated", description="")
    with pytest.raises(SplitError, match=r"kernel \(0, 1\) of frame 2"), writer:
        writer.write_calibration(**_calibration())
        writer.add_sequence("s", **seq)
    assert list(tmp_path.iterdir()) == []  # neither the split nor its temporary file
    with SplitWriter(path, split="x", source="simulated", description="") as writer:
        writer.write_calibration(**_calibration())
        with pytest.raises(SplitError, match="source_checksum"):
            writer.add_sequence("s", **{**seq, "attrs": {**seq["attrs"], "source_checksum": "x"}})
        frames = iter(list(data["rail-a"]["blurred"])[:2])  # 2 of 5: fails mid-write
        with pytest.raises(SplitError, match="5 frames"):
            writer.add_sequence("s", **{**data["rail-a"], "blurred": frames})
        writer.add_sequence("s", **data["rail-b"])  # the name is free again
    assert validate_split(path) == []
    with pytest.raises(SplitError, match="source"):
        SplitWriter(path, split="x", source="guessed", description="")
    empty = SplitWriter(path, split="x", source="simulated", description="")
    with pytest.raises(SplitError, match="write_calibration"), empty:
        pass


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".partial"))


def test_writer_uses_a_hidden_temporary_file_beside_the_output(tmp_path: Path, data: Any) -> None:
    path = tmp_path / "Sp05.h5"
    with SplitWriter(path, split="Sp05", source="simulated") as writer:
        (temporary,) = _leftovers(tmp_path)
        assert temporary.startswith(".Sp05.h5.") and not path.exists()
        writer.write_calibration(**_calibration())
        writer.add_sequence("rail-b", **data["rail-b"])
    assert _leftovers(tmp_path) == [] and validate_split(path) == []
    assert path.stat().st_mode & 0o044 == 0o044  # readable like any new file, not 0600


@pytest.mark.parametrize("where", ["create_dataset", "close", "replace"])
def test_full_disk_gives_one_line_and_leaves_the_old_output(
    tmp_path: Path, data: Any, monkeypatch: pytest.MonkeyPatch, where: str
) -> None:
    path = tmp_path / "Sp05.h5"
    path.write_bytes(b"the previous split")
    full = OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    if where == "create_dataset":  # h5py raises OSError(28) when a write fails

        def create_dataset(self: h5py.Group, name: str, *args: Any, **kwargs: Any) -> None:
            raise full

        monkeypatch.setattr(h5py.Group, "create_dataset", create_dataset)
    elif where == "close":  # and RuntimeError, errno only in HDF5's message, when closing
        close = h5py.File.close

        def failing_close(self: h5py.File) -> None:
            close(self)
            raise RuntimeError(
                "Disable slist on flush dest failure failed (file write failed: "
                "errno = 28, error message = 'No space left on device')"
            )

        monkeypatch.setattr(h5py.File, "close", failing_close)
    else:  # the rename onto the output

        def replace(source: Any, target: Any) -> None:
            raise full

        monkeypatch.setattr("lbds.dataset.split_writer.os.replace", replace)
    with (
        pytest.raises(OutputError) as caught,
        SplitWriter(path, split="Sp05", source="simulated") as writer,
    ):
        writer.write_calibration(**_calibration())
        writer.add_sequence("rail-b", **data["rail-b"])
    assert str(caught.value) == f"no space left on {path}; free some space or write elsewhere"
    assert _leftovers(tmp_path) == []
    assert path.read_bytes() == b"the previous split"


def test_schema_is_json_with_the_contract() -> None:
    layout = json.loads((SCHEMA_DIR / "split_layout.json").read_text())
    assert layout["format"] == "lbds-split"
    assert layout["filters"]["allowed"] == ["gzip", "shuffle"]
    seq = layout["root"]["members"]["sequences"]["each"]["node"]
    assert seq["members"]["frames"]["members"]["sharp"]["optional"] is True
    assert seq["members"]["psf"]["members"]["kernels"]["shape"] == [["N", "Gy", "Gx", "kh", "kw"]]


def test_colour_frames_without_sharp_uniform_psf_no_corners(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    n = 2
    path = tmp_path / "colour.h5"
    with SplitWriter(path, split="zoom", source="recorded", description="") as writer:
        writer.write_calibration(**_calibration())
        writer.add_sequence(
            "zoom-000",
            attrs={**_sequence(0, 1)["attrs"], "seed": 3},
            blurred=rng.integers(0, 256, size=(n, H, W, 3), dtype=np.uint8),
            t_exposure=[[0.0, 0.1], [0.5, 0.6]],
            blur_px=[1.0, 2.0],
            blur_estimate_px=[np.nan, 2.5],
            kernels=np.full((n, 1, 1, 3, 3), 1 / 9),
            centers=[[[W / 2, H / 2]]],
            corners_points=np.zeros((0, 2)),
            corners_offsets=[0, 0, 0],
            motion={},
        )
    assert validate_split(path) == []
    with open_split(path) as split:
        seq = split.sequences["zoom-000"]
        frame = seq[1]
        assert frame.blurred.shape == (H, W, 3)
        assert frame.sharp is None and not seq.has_sharp
        assert frame.corners.shape == (0, 2)
        assert frame.motion == {}
        assert np.isnan(seq[0].blur_estimate_px)
        assert seq.attrs["seed"] == 3


@pytest.mark.parametrize("method", ["fork", "spawn"])
def test_sequence_in_worker_processes(split_file: Path, data: Any, method: str) -> None:
    # What a PyTorch DataLoader with workers does: pickle the dataset, read in other processes.
    if method not in multiprocessing.get_all_start_methods():
        pytest.skip(f"no {method} start method here")
    split = open_split(split_file)
    seq = split.sequences["rail-a"]
    seq[0]  # the parent has the file open before the workers start
    with multiprocessing.get_context(method).Pool(2) as pool:
        frames = pool.starmap(operator.getitem, [(seq, i) for i in range(len(seq))], chunksize=1)
    split.close()
    for frame, blurred, kernels in zip(
        frames, data["rail-a"]["blurred"], data["rail-a"]["kernels"], strict=True
    ):
        np.testing.assert_array_equal(frame.blurred, blurred)
        np.testing.assert_array_equal(frame.psf, kernels)


def test_validate_and_info_commands(split_file: Path, tmp_path: Path) -> None:
    """`lbds validate` and `lbds info` on a split, as users run them."""
    lbds = str(Path(sys.executable).with_name("lbds"))
    good = subprocess.run([lbds, "validate", str(split_file)], capture_output=True, text=True)
    assert good.returncode == 0 and "valid lbds split" in good.stdout
    broken = _copy(split_file, tmp_path / "broken.h5")
    with h5py.File(broken, "a") as f:
        del f["sequences/rail-a/frames/blur_px"]
    bad = subprocess.run([lbds, "validate", str(broken)], capture_output=True, text=True)
    assert bad.returncode == 1
    assert "sequences/rail-a/frames/blur_px" in bad.stderr
    assert bad.stderr.strip().splitlines()[-1].startswith(f"lbds: error: {broken}: 1 problem")
    info = subprocess.run([lbds, "info", str(split_file), "--json"], capture_output=True, text=True)
    assert info.returncode == 0, info.stderr
    sequences = json.loads(info.stdout)["sequences"]
    assert [(q["sequence"], q["frames"]) for q in sequences] == [("rail-a", 5), ("rail-b", 3)]
