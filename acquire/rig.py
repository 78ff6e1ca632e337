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
"""

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from lbds.schemas.errors import ConfigError


@dataclass(frozen=True)
class Rig:
    """A parsed rig file."""

    name: str
    devices: dict[str, dict[str, Any]]
    calibration: dict[str, Any] = field(default_factory=dict)
    source: str = ""


def load_rig(path: Path) -> Rig:
    """Read and check a rig file.

    Raises:
        ConfigError: the file is missing, not YAML, or a device lacks a backend.
    """
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as err:
        raise ConfigError(f"rig file {path}: cannot read ({err.strerror})") from err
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
    calibration = data.get("calibration") or {}
    if not isinstance(calibration, dict):
        raise ConfigError(f"rig file {path}: 'calibration:' must be a mapping")
    return Rig(str(data.get("name", path.stem)), devices, calibration, str(path))


def save_rig(rig: Rig, path: Path) -> None:
    """Write a rig file (what ``lbds emulate --rig-out`` does)."""
    body: dict[str, Any] = {"name": rig.name, "devices": rig.devices}
    if rig.calibration:
        body["calibration"] = rig.calibration
    partial = path.with_name(path.name + ".partial")
    partial.write_text(yaml.safe_dump(body, sort_keys=False))
    partial.replace(path)  # atomic: a recorder waiting for the file never reads half of it
