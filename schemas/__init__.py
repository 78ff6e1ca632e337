"""Message definitions and file-format contracts of lbds recordings.

``ros2/<package>/msg/<Type>.msg`` holds the ROS 2 message definitions that a recording embeds as
``ros2msg`` schemas: the standard ones lbds uses (copied from ROS 2) and the custom
``lbds_msgs`` ones for device-native data. :func:`msg_definition` returns the text MCAP stores for
a type: its own definition followed by every type it depends on, in the ``ros2msg`` format that
Foxglove, ``ros2 bag`` and rosbags read.
"""

import platform
import re
from functools import cache
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import yaml

from lbds.schemas.errors import ConfigError

SCHEMA_DIR = Path(__file__).resolve().parent
MSG_DIR = SCHEMA_DIR / "ros2"

_BUILTIN_TYPES = {
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
    "int32", "uint32", "int64", "uint64", "string", "wstring",
}  # fmt: skip
_SEPARATOR = "=" * 80


def _msg_path(type_name: str) -> Path:
    package, _, name = type_name.partition("/msg/")
    return MSG_DIR / package / "msg" / f"{name}.msg"


def _field_types(text: str, package: str) -> list[str]:
    """The complex types a definition refers to, as ``pkg/msg/Name``."""
    found: list[str] = []
    for line in text.splitlines():
        tokens = line.split("#", 1)[0].split()
        if len(tokens) < 2 or "=" in tokens[1]:  # blank, comment or constant
            continue
        base = re.sub(r"(\[.*\]|<=\d+)$", "", tokens[0])
        if base in _BUILTIN_TYPES:
            continue
        pkg, _, name = base.rpartition("/")
        found.append(f"{pkg or package}/msg/{name}")
    return found


@cache
def msg_definition(type_name: str) -> str:
    """The ``ros2msg`` schema text of a message type, with its dependencies appended.

    Args:
        type_name: e.g. ``"sensor_msgs/msg/Image"`` or ``"lbds_msgs/msg/FogSample"``.

    Raises:
        ConfigError: the type has no ``.msg`` file under ``schemas/ros2``.
    """
    order: list[str] = []
    texts: dict[str, str] = {}
    pending = [type_name]
    while pending:
        current = pending.pop(0)
        if current in texts:
            continue
        path = _msg_path(current)
        if not path.is_file():
            raise ConfigError(f"message type {current}: no definition at {path}")
        texts[current] = path.read_text()
        order.append(current)
        pending.extend(_field_types(texts[current], current.split("/")[0]))
    parts = [texts[type_name].strip()]
    for dep in order[1:]:
        package, _, name = dep.partition("/msg/")
        parts.append(f"{_SEPARATOR}\nMSG: {package}/{name}\n{texts[dep].strip()}")
    return "\n".join(parts) + "\n"


def lbds_version() -> str:
    """The installed lbds version (recorded in every file lbds writes)."""
    try:
        return version("lbds")
    except PackageNotFoundError:
        return "0+unknown"


#: The libraries whose versions shape what lbds writes (rendered pixels, PSFs, compression).
DATA_LIBRARIES = ("numpy", "scipy", "opencv-python-headless", "scikit-image", "h5py", "mcap")


@cache
def software_versions() -> dict[str, str]:
    """Python's, lbds's and :data:`DATA_LIBRARIES`' installed versions (``"absent"`` if not).

    Written into every recording's ``lbds.run`` record and every split, so that two files made
    from the same seed with different versions can be told apart (the same seed gives the same
    bytes only with the same versions: ``requirements.txt`` pins them).
    """
    versions = {"python": platform.python_version(), "lbds": lbds_version()}
    for name in DATA_LIBRARIES:
        try:
            versions[name] = version(name)
        except PackageNotFoundError:
            versions[name] = "absent"
    return versions


@cache
def frame_spec(name: str) -> dict[str, Any]:
    """A declared serial frame format, e.g. ``frame_spec("fog_vg941_3md")``.

    Raises:
        ConfigError: no ``schemas/<name>.yaml``.
    """
    path = SCHEMA_DIR / f"{name}.yaml"
    if not path.is_file():
        raise ConfigError(f"frame spec {name!r}: no file {path}")
    spec: dict[str, Any] = yaml.safe_load(path.read_text())
    return spec
