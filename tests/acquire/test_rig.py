"""Rig files: the shipped example loads, and broken ones fail naming the problem."""

from pathlib import Path

import pytest

from lbds.acquire.rig import Rig, load_rig, save_rig
from lbds.schemas.errors import ConfigError, InputError
from lbds.schemas.recording.compression import ChunkCompression

EXAMPLE = Path(__file__).resolve().parents[2] / "rig.example.yaml"


def test_the_example_rig_file_loads() -> None:
    rig = load_rig(EXAMPLE)
    assert set(rig.devices) == {"fog", "imu", "mocap", "camera"}
    assert rig.devices["imu"] == {"backend": "gx1", "port": "/dev/ttyUSB1", "baud": 115200}
    assert rig.calibration["image_size"] == [1280, 960]
    assert str(rig.compression) == "zstd:1"


def test_the_compression_is_read_and_written_back(tmp_path: Path) -> None:
    rig = Rig("x", {"fog": {"backend": "fog_vg941"}}, compression=ChunkCompression("lz4", None))
    save_rig(rig, tmp_path / "r.yaml")
    assert load_rig(tmp_path / "r.yaml").compression == ChunkCompression("lz4", None)


def test_round_trip(tmp_path: Path) -> None:
    rig = Rig("x", {"fog": {"backend": "fog_vg941", "port": "/dev/pts/3"}}, {"a": 1})
    save_rig(rig, tmp_path / "r.yaml")
    again = load_rig(tmp_path / "r.yaml")
    assert (again.name, again.devices, again.calibration) == (
        rig.name,
        rig.devices,
        rig.calibration,
    )


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("devices: [1, 2]", "needs a 'devices:' mapping"),
        ("devices:\n  fog: {port: /dev/ttyS0}", "device 'fog' needs a 'backend:' key"),
        ("devices: {a: {backend: x}\n", "not valid YAML"),
        ("devices: {a: {backend: x}}\ncompression: gzip", "compression 'gzip': give zstd"),
    ],
)
def test_broken_rig_files_name_the_problem(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "rig.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=message):
        load_rig(path)
    with pytest.raises(InputError, match=r"missing\.yaml: no such file"):
        load_rig(tmp_path / "missing.yaml")


def test_calibration_files_are_laid_over_the_rig_files_calibration(tmp_path: Path) -> None:
    (tmp_path / "camera.yaml").write_text(
        "camera_matrix: [[400, 0, 300], [0, 400, 200], [0, 0, 1]]\n"
        "distortion: [0.01, 0.02, 0.0, 0.0]\nlens_model: fisheye\nline_delay_s: 2.0e-5\n"
    )
    rig_file = tmp_path / "rig.yaml"
    rig_file.write_text(
        "devices: {fog: {backend: fog_vg941, port: /dev/null}}\n"
        "calibration: {camera_matrix: [[1720, 0, 639.5], [0, 1720, 479.5], [0, 0, 1]], "
        "image_size: [1280, 960]}\ncalibration_files: [camera.yaml]\n"
    )
    rig = load_rig(rig_file)
    assert rig.calibration["lens_model"] == "fisheye" and rig.calibration["image_size"] == [
        1280,
        960,
    ]
    (tmp_path / "camera.yaml").write_text("camera_matrix: [[1, 0], [0, 1]]\n")
    with pytest.raises(ConfigError, match=r"camera\.yaml: calibration camera_matrix has shape"):
        load_rig(rig_file)
