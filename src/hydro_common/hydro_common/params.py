"""Typed, validated parameters shared by the core modules and the ROS nodes.

Every tunable value of the stack is described once, by a :class:`ParamSpec` (name, type, unit,
range, description). The core classes parse a flat ``{dotted.name: value}`` mapping against their
specs with :func:`parse_params`; the ROS nodes declare the same specs as ROS 2 parameters with
descriptors, so a value is checked by one piece of code whichever way it arrives.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from hydro_common.errors import ConfigError


class _Required:
    def __repr__(self) -> str:
        return "REQUIRED"


REQUIRED: Any = _Required()

#: ``ParamSpec.length`` value meaning "one entry per joint".
PER_JOINT = -1


@dataclass(frozen=True)
class ParamSpec:
    """Description of one parameter.

    ``kind`` is one of ``float``, ``int``, ``bool``, ``str``. ``length`` is ``None`` for a
    scalar, ``PER_JOINT`` for an array with one entry per joint, or a fixed array length.
    ``low``/``high`` bound every element (inclusive unless ``low_open``/``high_open``).
    """

    name: str
    kind: type
    description: str
    unit: str = ""
    length: int | None = None
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    choices: tuple[str, ...] | None = None
    default: Any = REQUIRED

    @property
    def is_array(self) -> bool:
        return self.length is not None

    def doc(self) -> str:
        """One line for a ROS parameter descriptor: description, unit and range."""
        text = self.description
        if self.unit:
            text += f" [{self.unit}]"
        if self.low is not None or self.high is not None:
            lo = "(" if self.low_open else "["
            hi = ")" if self.high_open else "]"
            text += f" range {lo}{self.low if self.low is not None else '-inf'}, "
            text += f"{self.high if self.high is not None else 'inf'}{hi}"
        if self.choices:
            text += f" one of {', '.join(self.choices)}"
        return text


def _check_scalar(spec: ParamSpec, key: str, value: Any) -> Any:
    kind = spec.kind
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
            raise ConfigError(key, f"expected a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(key, f"must be finite, got {value!r}")
    elif kind is int:
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise ConfigError(key, f"expected an integer, got {value!r}")
        value = int(value)
    elif kind is bool:
        if not isinstance(value, (bool, np.bool_)):
            raise ConfigError(key, f"expected true or false, got {value!r}")
        value = bool(value)
    elif kind is str:
        if not isinstance(value, str):
            raise ConfigError(key, f"expected a string, got {value!r}")
        if spec.choices is not None and value not in spec.choices:
            raise ConfigError(key, f"unknown value {value!r}; expected one of {', '.join(spec.choices)}")
        return value
    if spec.low is not None and (value < spec.low or (spec.low_open and value == spec.low)):
        op = ">" if spec.low_open else ">="
        raise ConfigError(key, f"must be {op} {spec.low}, got {value}")
    if spec.high is not None and (value > spec.high or (spec.high_open and value == spec.high)):
        op = "<" if spec.high_open else "<="
        raise ConfigError(key, f"must be {op} {spec.high}, got {value}")
    return value


def check_value(spec: ParamSpec, value: Any, n_joints: int | None, key: str | None = None) -> Any:
    """Validate one value against its spec; return it normalised (float arrays as ndarray).

    Raises :class:`ConfigError` naming ``key`` (default: the spec's name).
    """
    key = key or spec.name
    if not spec.is_array:
        if isinstance(value, (list, tuple, np.ndarray)):
            raise ConfigError(key, f"expected a single value, got a list {list(value)!r}")
        return _check_scalar(spec, key, value)
    if isinstance(value, (str, bytes)) or not isinstance(value, Iterable):
        raise ConfigError(key, f"expected a list, got {value!r}")
    items = list(value)
    expected = n_joints if spec.length == PER_JOINT else spec.length
    if expected is not None and len(items) != expected:
        what = "one per joint" if spec.length == PER_JOINT else "fixed length"
        raise ConfigError(key, f"expected {expected} entries ({what}), got {len(items)}")
    checked = [_check_scalar(spec, f"{key}[{i}]", v) for i, v in enumerate(items)]
    if spec.kind is float:
        return np.asarray(checked, dtype=float)
    return checked


def parse_params(
    specs: Iterable[ParamSpec],
    values: Mapping[str, Any],
    n_joints: int | None = None,
    section: str = "",
    allow_unknown: bool = False,
) -> dict[str, Any]:
    """Validate ``values`` (flat, dotted names) against ``specs`` and return the parsed dict.

    A missing required key, a value of the wrong type, length or range, and (unless
    ``allow_unknown``) an unknown key all raise :class:`ConfigError` with the full key name.
    """
    prefix = f"{section}." if section else ""
    spec_list = list(specs)
    known = {s.name for s in spec_list}
    if not allow_unknown:
        for key in values:
            if key not in known:
                raise ConfigError(prefix + key, "unknown parameter (misspelt, or not used by this node)")
    out: dict[str, Any] = {}
    for spec in spec_list:
        if spec.name in values:
            out[spec.name] = check_value(spec, values[spec.name], n_joints, prefix + spec.name)
        elif spec.default is REQUIRED:
            raise ConfigError(prefix + spec.name, f"missing required parameter: {spec.doc()}")
        else:
            default = spec.default
            if spec.length == PER_JOINT and n_joints is not None and not isinstance(default, (list, tuple)):
                default = [default] * n_joints
            out[spec.name] = check_value(spec, default, n_joints, prefix + spec.name)
    return out


def check_joint_names(specs: Iterable[ParamSpec], values: Mapping[str, Any], section: str = "") -> int:
    """The joint count from ``joint_names``, checked first and against the per-joint lists given.

    ``joint_names`` missing, empty, not strings or not unique raises :class:`ConfigError` naming it.
    When most per-joint lists in ``values`` have another length than ``joint_names``, the names are
    the odd one out and the error names ``joint_names`` (not the first list that disagrees); when
    only a few disagree, ``parse_params`` names those.
    """
    key = f"{section}.joint_names" if section else "joint_names"
    names = values.get("joint_names")
    if names is None:
        raise ConfigError(key, "missing required parameter: joint names, in URDF order (every node reads it; "
                          "put it in the /** section of the params file)")
    if (isinstance(names, (str, bytes)) or not isinstance(names, Iterable)
            or not (names := list(names)) or not all(isinstance(n, str) and n for n in names)):
        raise ConfigError(key, f"expected a non-empty list of joint names, got {names!r}")
    if len(set(names)) != len(names):
        raise ConfigError(key, f"joint names must be unique, got {names!r}")
    n = len(names)
    given = {s.name: len(values[s.name]) for s in specs
             if s.length == PER_JOINT and s.name != "joint_names" and isinstance(values.get(s.name), (list, tuple))}
    wrong = {name: m for name, m in given.items() if m != n}
    if wrong and 2 * len(wrong) > len(given):
        prefix = f"{section}." if section else ""
        lengths = "/".join(str(m) for m in sorted(set(wrong.values())))
        example = ", ".join(prefix + name for name in list(wrong)[:2])
        raise ConfigError(key, f"{n} joint names {names}, but {len(wrong)} of {len(given)} per-joint parameters "
                          f"have {lengths} entries (e.g. {example}); one entry per joint everywhere")
    return n
