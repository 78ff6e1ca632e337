"""The benchmark's methods, their parameters, and the checks of ``lbds bench``'s options."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from typing import Any

from lbds.schemas.errors import ConfigError
from lbds.tools.metrics import DETECTORS

__all__ = [
    "DEFAULT_PARAMS",
    "METHODS",
    "METHOD_LABELS",
    "PARAM_RANGES",
    "SINGLE_FRAME",
    "check_detectors",
    "check_methods",
    "check_param",
    "method_params",
    "parse_param",
]

#: The methods and their default parameters (keyword arguments of :mod:`lbds.tools.restoration`).
DEFAULT_PARAMS: dict[str, dict[str, Any]] = {
    "none": {},
    "wiener": {"nsr": 0.01},
    "rl": {"iterations": 30},
    "krishnan": {"lam": 2000.0, "alpha": 2.0 / 3.0},
    "mid": {"mode": "rl", "iterations": 30, "nsr": 0.003},
}
METHODS: tuple[str, ...] = tuple(DEFAULT_PARAMS)
#: Display names, as the thesis's tables spell them.
METHOD_LABELS: dict[str, str] = {
    "none": "No-DB",
    "wiener": "Wiener",
    "rl": "R-L",
    "krishnan": "Krishnan",
    "mid": "MID",
}
#: The single-frame methods and the :mod:`lbds.tools.restoration` function each one runs.
SINGLE_FRAME: dict[str, str] = {
    "wiener": "wiener",
    "rl": "richardson_lucy",
    "krishnan": "krishnan_fergus",
}
#: The type and range of every method parameter: (int|float, lowest, highest) or the choices.
#: The bounds keep the work bounded (iterations) and the filters defined (nsr, lam > 0).
PARAM_RANGES: dict[tuple[str, str], tuple[type, float, float] | tuple[str, ...]] = {
    ("wiener", "nsr"): (float, 1e-8, 10.0),
    ("rl", "iterations"): (int, 1, 1000),
    ("krishnan", "lam"): (float, 1e-3, 1e7),
    ("krishnan", "alpha"): (float, 0.1, 2.0),
    ("mid", "mode"): ("rl", "select", "regularised"),
    ("mid", "iterations"): (int, 1, 1000),
    ("mid", "nsr"): (float, 1e-8, 10.0),
}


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


def check_methods(methods: Sequence[str]) -> tuple[str, ...]:
    """The methods, checked and without duplicates.

    Raises:
        ConfigError: an unknown name or an empty list.
    """
    return _check_names(methods, METHODS, "--methods", "method")


def check_detectors(detectors: Sequence[str]) -> tuple[str, ...]:
    """The detectors, checked and without duplicates.

    Raises:
        ConfigError: an unknown name or an empty list.
    """
    return _check_names(detectors, DETECTORS, "--detectors", "detector")


def method_params(
    methods: Sequence[str], overrides: Mapping[str, Mapping[str, Any]] | None
) -> dict[str, dict[str, Any]]:
    """Each method's parameters: the defaults updated with ``overrides``.

    Raises:
        ConfigError: an override for a method not run, or a parameter the method does not take.
    """
    out = {m: dict(DEFAULT_PARAMS[m]) for m in methods}
    for method, values in (overrides or {}).items():
        if method not in out:
            raise ConfigError(
                f"--param {method}.…: {method!r} is not among the methods run ({', '.join(out)})"
            )
        for key, value in values.items():
            if key not in DEFAULT_PARAMS[method]:
                known = ", ".join(DEFAULT_PARAMS[method]) or "none"
                raise ConfigError(
                    f"--param {method}.{key}: {method} has no parameter {key!r} (it takes {known})"
                )
            out[method][key] = check_param(method, key, value)
    return out


def check_param(method: str, key: str, value: Any) -> Any:
    """A method parameter of the right type and within :data:`PARAM_RANGES`.

    Raises:
        ConfigError: naming the parameter, the value and what it must be.
    """
    spec = PARAM_RANGES[(method, key)]
    name = f"--param {method}.{key}={value!r}"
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
