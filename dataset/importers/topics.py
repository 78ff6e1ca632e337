"""Which of a source's streams an import takes: found automatically when unambiguous (pure).

A source (a bag's topics, an ASL folder's sensor folders) offers named streams of some types.
Per role (image, IMU, pose, camera info) :func:`choose` takes the one the user named, or the only
one of the role's types; with none it returns None (or refuses, for a required role), with
several it refuses with one line listing the candidates and naming the option to pass.
"""

from collections.abc import Mapping
from dataclasses import dataclass

from lbds.schemas.errors import ConfigError, InputError


@dataclass(frozen=True)
class Role:
    """One kind of stream an import reads.

    Attributes:
        name: for messages ("image", "IMU", ...).
        option: the command-line option that names its topic.
        types: the message types that can fill it.
        required: whether an import without it is refused.
    """

    name: str
    option: str
    types: tuple[str, ...]
    required: bool = False


def choose(source: str, available: Mapping[str, str], role: Role, given: str | None) -> str | None:
    """The stream of ``role`` among ``available`` (name → type).

    Raises:
        ConfigError: ``given`` is not there or of another type; several candidates and none given.
        InputError: a required role has no candidate at all.
    """
    if given is not None:
        if given not in available:
            raise ConfigError(
                f"{source}: {role.option} {given}: no such topic; it has {_listing(available)}"
            )
        if available[given] not in role.types:
            raise ConfigError(
                f"{source}: {role.option} {given} is a {available[given]}, not "
                f"{' or '.join(role.types)}"
            )
        return given
    candidates = sorted(name for name, type_name in available.items() if type_name in role.types)
    if len(candidates) == 1:
        return candidates[0]
    if len(candidates) > 1:
        raise ConfigError(
            f"{source}: {len(candidates)} {role.name} topics ({', '.join(candidates)}); choose "
            f"one with {role.option} TOPIC"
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
