"""Which of a source's streams an import takes: found automatically when unambiguous (pure).

A source (a bag's topics, an ASL folder's sensor folders) offers named streams of some types.
Per role (image, IMU, pose, camera info) :func:`choose` takes the one the user named, or the only
one of the role's types; with none it returns None (or refuses, for a required role), with
several it refuses with one line listing the candidates (the error's ``remedy`` is the role's
:class:`~lbds.dataset.importers.sources.TopicChoice` field, for a front end to name its option).
"""

from collections.abc import Mapping
from dataclasses import dataclass

from lbds.schemas.errors import ConfigError, InputError


@dataclass(frozen=True)
class Role:
    """One kind of stream an import reads.

    Attributes:
        name: for messages ("image", "IMU", ...).
        parameter: the :class:`~lbds.dataset.importers.sources.TopicChoice` field that names its
            topic (``image``, ``imu``, ``pose``, ``camera_info``).
        types: the message types that can fill it.
        required: whether an import without it is refused.
    """

    name: str
    parameter: str
    types: tuple[str, ...]
    required: bool = False


def choose(source: str, available: Mapping[str, str], role: Role, given: str | None) -> str | None:
    """The stream of ``role`` among ``available`` (name → type).

    Raises:
        ConfigError: ``given`` is not there or of another type (its ``parameter`` is the role's);
            several candidates and none given (its ``remedy`` is the role's).
        InputError: a required role has no candidate at all.
    """
    if given is not None:
        if given not in available:
            raise ConfigError(
                f"{given}: {source} has no such topic; it has {_listing(available)}",
                parameter=role.parameter,
            )
        if available[given] not in role.types:
            raise ConfigError(
                f"{given} is a {available[given]} in {source}, not {' or '.join(role.types)}",
                parameter=role.parameter,
            )
        return given
    candidates = sorted(name for name, type_name in available.items() if type_name in role.types)
    if len(candidates) == 1:
        return candidates[0]
    if len(candidates) > 1:
        raise ConfigError(
            f"{source}: {len(candidates)} {role.name} topics ({', '.join(candidates)}); choose one",
            remedy=role.parameter,
        )
    if role.required:
        raise InputError(
            f"{source}: no {role.name} topic ({' or '.join(role.types)}); it has "
            f"{_listing(available)}"
        )
    return None


def _listing(available: Mapping[str, str]) -> str:
    if not available:
        return "no topics"
    return ", ".join(f"{name} ({type_name})" for name, type_name in sorted(available.items()))
