"""Rig files: which devices a recording reads, through which backend, with which settings.

A rig file is YAML (``rig.example.yaml`` is the annotated example)::

    name: sensorhex            # free text, stored in the recording
    devices:
      fog:   {backend: fog_vg941, port: /dev/ttyUSB0, baud: 115200}
      imu:   {backend: gx1, port: /dev/ttyUSB1, baud: 115200}
      mocap: {backend: natnet, server: 192.168.0.106, multicast: 239.255.42.99}
      camera: {backend: aravis, pixel_format: Mono8, exposure_s: 0.03, frame_rate_hz: 15}
    calibration:               # optional: stored as the lbds.calibration record
      camera_matrix: [[1720.4, 0, 639.5], [0, 1720.4, 479.5], [0, 0, 1]]
    calibration_files:         # optional: lbds calibrate's outputs, laid over calibration:
      - camera.yaml            # (paths relative to the rig file)
      - rig-calibration.yaml
    compression: zstd          # optional: the chunks' codec (zstd = zstd:1, zstd:LEVEL, lz4, none)
"""

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from lbds.schemas.calibration import with_overrides
from lbds.schemas.errors import ConfigError, InputError, LbdsError, OutputError
from lbds.schemas.outputs import temporary_path, write_text
from lbds.schemas.recording.compression import DEFAULT_COMPRESSION, ChunkCompression


@dataclass(frozen=True)
class Rig:
    """A parsed rig file."""

    name: str
    devices: dict[str, dict[str, Any]]
    calibration: dict[str, Any] = field(default_factory=dict)
    source: str = ""
    compression: ChunkCompression = DEFAULT_COMPRESSION


def load_rig(path: Path) -> Rig:
    """Read and check a rig file.

    Raises:
        InputError: there is no such file.
        ConfigError: the file cannot be read, is not YAML, or a device lacks a backend.
    """
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except FileNotFoundError as err:
        raise InputError(f"rig file {path}: no such file") from err
    except OSError as err:
        raise ConfigError(f"rig file {path}: cannot read ({err.strerror})") from err
    except UnicodeDecodeError as err:
        raise ConfigError(f"rig file {path}: not a text file (YAML); give a rig file") from err
    except yaml.YAMLError as err:
        raise ConfigError(f"rig file {path}: not valid YAML ({err})".replace("\n", " ")) from err
    if not isinstance(data, dict) or not isinstance(data.get("devices"), dict):
        raise ConfigError(f"rig file {path}: needs a 'devices:' mapping of name → settings")
    devices: dict[str, dict[str, Any]] = {}
    for name, settings in data["devices"].items():
        if not isinstance(settings, dict) or "backend" not in settings:
            raise ConfigError(f"rig file {path}: device {name!r} needs a 'backend:' key")
        devices[str(name)] = dict(settings)
    if not devices:
        raise ConfigError(f"rig file {path}: no devices")
    try:
        compression = ChunkCompression.parse(str(data.get("compression", DEFAULT_COMPRESSION)))
    except ConfigError as err:
        raise ConfigError(f"rig file {path}: {err}") from err
    name = str(data.get("name", path.stem))
    return Rig(name, devices, _calibration(data, path), str(path), compression)


def _calibration(data: dict[str, Any], path: Path) -> dict[str, Any]:
    """The rig file's ``calibration:`` with its ``calibration_files:`` laid over it, checked."""
    calibration = data.get("calibration") or {}
    if not isinstance(calibration, dict):
        raise ConfigError(f"rig file {path}: 'calibration:' must be a mapping")
    files = data.get("calibration_files") or []
    if not isinstance(files, list) or not all(isinstance(name, str) for name in files):
        raise ConfigError(f"rig file {path}: 'calibration_files:' must be a list of file names")
    try:
        return with_overrides(
            calibration, [path.parent / name for name in files], source=f"rig file {path}"
        )
    except LbdsError as err:
        raise ConfigError(str(err)) from err


def check_rig_output(path: Path) -> None:
    """Refuse to write a rig file over anything but a ``.yaml`` rig file.

    Raises:
        OutputError: the name does not end in ``.yaml``/``.yml``, the file exists and is not a
            rig file (a recording, say), which writing would destroy, or its folder cannot be
            written (checked now, before any emulator starts). Its ``parameter`` is ``"rig_out"``.
    """
    if path.suffix not in (".yaml", ".yml"):
        raise OutputError(
            f"{path}: a rig file ends in .yaml; give such a name", parameter="rig_out"
        )
    if path.exists():
        try:
            load_rig(path)
        except ConfigError as err:
            raise OutputError(
                f"{path}: exists and is not a rig file; remove it or choose another name",
                parameter="rig_out",
            ) from err
    temporary_path(path).unlink()  # raises the one-line "cannot write …" of a read-only folder


def save_rig(rig: Rig, path: Path) -> None:
    """Write a rig file (the one ``lbds emulate`` writes for its emulators), all at once.

    A recorder waiting for the file never reads half of it
    (:func:`~lbds.schemas.outputs.write_text`).
    """
    body: dict[str, Any] = {"name": rig.name, "devices": rig.devices}
    if rig.calibration:
        body["calibration"] = rig.calibration
    if rig.compression != DEFAULT_COMPRESSION:
        body["compression"] = str(rig.compression)
    write_text(path, yaml.safe_dump(body, sort_keys=False), label="rig file")
