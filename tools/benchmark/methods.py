"""The benchmark's methods, their parameters, and the checks of ``lbds bench``'s options."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from typing import Any

from lbds.schemas.errors import ConfigError
from lbds.tools.benchmark.builtin import BUILT_IN, SINGLE_FRAME
from lbds.tools.benchmark.registry import Method, available_methods, load_method
from lbds.tools.metrics import DETECTORS

__all__ = [
    "DEFAULT_PARAMS",
    "METHODS",
    "METHOD_LABELS",
    "PARAM_RANGES",
    "SINGLE_FRAME",
    "check_detectors",
    "check_param",
    "method_params",
    "parse_param",
    "resolve_methods",
]

#: The built-in methods' default parameters (keyword arguments of :mod:`lbds.tools.restoration`).
DEFAULT_PARAMS: dict[str, dict[str, Any]] = {m.name: dict(m.defaults) for m in BUILT_IN}
#: The built-in methods' names.
METHODS: tuple[str, ...] = tuple(DEFAULT_PARAMS)
#: Display names, as the thesis's tables spell them.
METHOD_LABELS: dict[str, str] = {m.name: m.label for m in BUILT_IN}
#: The type and range of every built-in method parameter: (int|float, lowest, highest) or the
#: choices. The bounds keep the work bounded (iterations) and the filters defined (nsr, lam > 0).
#: A plugin's parameters are checked against the type of their defaults only.
PARAM_RANGES: dict[tuple[str, str], tuple[type, float, float] | tuple[str, ...]] = {
    ("wiener", "nsr"): (float, 1e-8, 10.0),
    ("rl", "iterations"): (int, 1, 1000),
    ("krishnan", "lam"): (float, 1e-3, 1e7),
    ("krishnan", "alpha"): (float, 0.1, 2.0),
    ("mid", "mode"): ("rl", "select", "regularised"),
    ("mid", "iterations"): (int, 1, 1000),
    ("mid", "nsr"): (float, 1e-8, 10.0),
    ("gyro-rl", "iterations"): (int, 1, 1000),
    ("gyro-rl", "rows"): (int, 1, 16),
    ("gyro-rl", "cols"): (int, 1, 16),
    ("blind-rl", "iterations"): (int, 1, 1000),
    ("blind-rl", "max_length_px"): (float, 4.0, 500.0),
}


def resolve_methods(names: Sequence[str], specs: Sequence[str] = ()) -> dict[str, Method]:
    """The methods ``--methods`` names (built-in or entry points) and ``--method`` specs load.

    Raises:
        ConfigError: an unknown name, an empty list, a spec that does not load, or two methods
            of one name.
    """
    known = available_methods()
    chosen: dict[str, Method] = {}
    if any(n.strip() for n in names) or not specs:  # --method alone runs just those
        chosen = {n: known[n] for n in _check_names(names, tuple(known), "--methods", "method")}
    for spec in specs:
        loaded = load_method(spec)
        if loaded.name in chosen or loaded.name in known:
            taken = chosen.get(loaded.name) or known[loaded.name]
            raise ConfigError(
                f"--method {spec}: its name {loaded.name!r} is taken by {taken.origin}; give "
                "the function another name or @method(name=...)"
            )
        chosen[loaded.name] = loaded
    return chosen


def _check_names(
    names: Sequence[str], known: Sequence[str], option: str, kind: str
) -> tuple[str, ...]:
    """``names`` stripped, without empty ones and duplicates, each one of ``known``.

    Raises:
        ConfigError: naming the option (``--methods``) or the kind of name (``method``).
    """
    out = tuple(dict.fromkeys(n.strip() for n in names if n.strip()))
    if not out:
        raise ConfigError(f"{option} is empty; choose from {', '.join(known)}")
    for name in out:
        if name not in known:
            raise ConfigError(f"unknown {kind} {name!r}; choose from {', '.join(known)}")
    return out


def check_detectors(detectors: Sequence[str]) -> tuple[str, ...]:
    """The detectors, checked and without duplicates.

    Raises:
        ConfigError: an unknown name or an empty list.
    """
    return _check_names(detectors, DETECTORS, "--detectors", "detector")


def method_params(
    methods: Mapping[str, Method] | Sequence[str],
    overrides: Mapping[str, Mapping[str, Any]] | None,
) -> dict[str, dict[str, Any]]:
    """Each method's parameters: its defaults updated with ``overrides``.

    Args:
        methods: the methods (:func:`resolve_methods`), or built-in names.

    Raises:
        ConfigError: an override for a method not run, or a parameter the method does not take.
    """
    chosen = resolve_methods(methods) if not isinstance(methods, Mapping) else methods
    out = {name: dict(m.defaults) for name, m in chosen.items()}
    for name, values in (overrides or {}).items():
        if name not in out:
            raise ConfigError(
                f"--param {name}.…: {name!r} is not among the methods run ({', '.join(out)})"
            )
        for key, value in values.items():
            defaults = chosen[name].defaults
            if key not in defaults:
                known = ", ".join(defaults) or "none"
                raise ConfigError(
                    f"--param {name}.{key}: {name} has no parameter {key!r} (it takes {known})"
                )
            out[name][key] = check_param(name, key, value, default=defaults[key])
    return out


def check_param(method: str, key: str, value: Any, *, default: Any = None) -> Any:
    """A method parameter of the right type and within :data:`PARAM_RANGES` (a plugin's: of
    its default's type).

    Raises:
        ConfigError: naming the parameter, the value and what it must be.
    """
    name = f"--param {method}.{key}={value!r}"
    spec = PARAM_RANGES.get((method, key))
    if spec is None:  # a plugin's parameter: the type of its default
        kind = type(default)
        if default is None or (
            isinstance(value, kind) and not (isinstance(value, bool) and kind is not bool)
        ):
            return value
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            return float(value)
        raise ConfigError(f"{name}: give a {kind.__name__}, as its default {default!r}")
    if isinstance(spec[0], str):
        if value not in spec:
            raise ConfigError(f"{name}: choose one of {', '.join(map(str, spec))}")
        return value
    kind, low, high = spec
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{name}: give a number ({kind.__name__}) from {low:g} to {high:g}")
    if kind is int and not float(value).is_integer():
        raise ConfigError(f"{name}: give a whole number from {low:g} to {high:g}")
    if not (math.isfinite(value) and low <= value <= high):
        raise ConfigError(f"{name}: give a value from {low:g} to {high:g}")
    return kind(value)


def parse_param(text: str) -> tuple[str, str, Any]:
    """``"wiener.nsr=0.005"`` → ``("wiener", "nsr", 0.005)``; the value is JSON or a string.

    Raises:
        ConfigError: not of the form METHOD.KEY=VALUE.
    """
    head, sep, raw = text.partition("=")
    method, dot, key = head.strip().partition(".")
    if not sep or not dot or not method or not key:
        raise ConfigError(f"--param {text!r}: write METHOD.KEY=VALUE, e.g. wiener.nsr=0.005")
    try:
        value: Any = json.loads(raw)
    except ValueError:  # a bare word such as ``select``
        value = raw.strip()
    return method, key.strip(), value
