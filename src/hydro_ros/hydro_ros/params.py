"""ROS 2 parameters from :class:`~hydro_common.params.ParamSpec`: declare with descriptors, read back.

The nodes declare every spec the core reads, with a ``ParameterDescriptor`` carrying the type, the
description from :meth:`ParamSpec.doc` (unit and range included) and, for a bounded scalar, a
``FloatingPointRange`` or ``IntegerRange``. The values a node gets with ``--ros-args --params-file``
are read back into the flat ``{dotted.name: value}`` mapping the core classes parse, so one piece of
code (``parse_params`` and the core constructors) validates a value whichever way it arrives.

Only this module and the other ``ros_*`` modules of hydro_common import rclpy.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from typing import Any

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
    SetParametersResult,
)
from rclpy.exceptions import (
    InvalidParameterTypeException,
    InvalidParameterValueException,
    ParameterUninitializedException,
)
from rclpy.node import Node
from rclpy.parameter import Parameter

from hydro_common.errors import ConfigError, HydroError
from hydro_common.params import PER_JOINT, REQUIRED, ParamSpec, check_joint_names

#: Parameters every rclpy node has, or that ROS tools set (never reported as unknown).
ROS_BUILTIN_PARAMS = ("use_sim_time", "start_type_description_service")

_SCALAR_TYPES = {float: ParameterType.PARAMETER_DOUBLE, int: ParameterType.PARAMETER_INTEGER,
                 bool: ParameterType.PARAMETER_BOOL, str: ParameterType.PARAMETER_STRING}
_ARRAY_TYPES = {float: ParameterType.PARAMETER_DOUBLE_ARRAY, int: ParameterType.PARAMETER_INTEGER_ARRAY,
                bool: ParameterType.PARAMETER_BOOL_ARRAY, str: ParameterType.PARAMETER_STRING_ARRAY}
_TYPE_WORDS = {
    ParameterType.PARAMETER_DOUBLE: "a double (a number with a decimal point, e.g. 10.0)",
    ParameterType.PARAMETER_INTEGER: "an integer",
    ParameterType.PARAMETER_BOOL: "true or false",
    ParameterType.PARAMETER_STRING: "a string",
    ParameterType.PARAMETER_DOUBLE_ARRAY: "a list of doubles (each with a decimal point, e.g. [1.0, 2.0])",
    ParameterType.PARAMETER_INTEGER_ARRAY: "a list of integers",
    ParameterType.PARAMETER_BOOL_ARRAY: "a list of true/false",
    ParameterType.PARAMETER_STRING_ARRAY: "a list of strings",
}


def parameter_type(spec: ParamSpec) -> int:
    """The ``rcl_interfaces/ParameterType`` of a spec (scalar or array of its kind)."""
    table = _ARRAY_TYPES if spec.is_array else _SCALAR_TYPES
    try:
        return table[spec.kind]
    except KeyError:
        raise ConfigError(spec.name, f"no ROS parameter type for kind {spec.kind!r}") from None


def descriptor(spec: ParamSpec, read_only: bool = True) -> ParameterDescriptor:
    """A descriptor with type, description (unit, range, choices) and, for bounded scalars, a range.

    ROS ranges are inclusive; an open bound (``low_open``) is given as the closed one and the core's
    ``parse_params`` rejects the end point itself. Arrays get no range (ROS checks scalars only); the
    core checks every element.
    """
    d = ParameterDescriptor(name=spec.name, type=parameter_type(spec), description=spec.doc(),
                            read_only=read_only)
    if spec.choices:
        d.additional_constraints = "one of: " + ", ".join(spec.choices)
    if not spec.is_array and (spec.low is not None or spec.high is not None):
        if spec.kind is float:
            lo = -math.inf if spec.low is None else float(spec.low)
            hi = math.inf if spec.high is None else float(spec.high)
            d.floating_point_range = [FloatingPointRange(from_value=lo, to_value=hi, step=0.0)]
        elif spec.kind is int:
            lo_i = -(2**63) if spec.low is None else int(spec.low)
            hi_i = 2**63 - 1 if spec.high is None else int(spec.high)
            d.integer_range = [IntegerRange(from_value=lo_i, to_value=hi_i, step=0)]
    return d


def _default_value(spec: ParamSpec, n_joints: int | None) -> Any:
    default = spec.default
    if spec.length == PER_JOINT and not isinstance(default, (list, tuple)):
        if n_joints is None:
            raise ConfigError(spec.name, "a per-joint default needs joint_names, which is not set")
        default = [default] * n_joints
    if spec.is_array:
        return [spec.kind(v) for v in default]
    return spec.kind(default)


def _type_word(type_id: int) -> str:
    return _TYPE_WORDS.get(type_id, f"type {type_id}")


def declare_specs(node: Node, specs: Iterable[ParamSpec], n_joints: int | None,
                  runtime: Callable[[str], bool] | None = None, section: str = "") -> None:
    """Declare every spec as a ROS parameter (a required one without a default stays unset).

    ``runtime(name)`` tells which parameters may change at run time (the others are read-only).
    A value of the wrong type or outside a declared range raises :class:`ConfigError` naming the
    parameter (``section.name``), with what was expected.
    """
    prefix = f"{section}." if section else ""
    for spec in specs:
        if node.has_parameter(spec.name):
            continue
        desc = descriptor(spec, read_only=not (runtime is not None and runtime(spec.name)))
        try:
            if spec.default is REQUIRED:
                node.declare_parameter(spec.name, Parameter.Type(desc.type), desc)
            else:
                node.declare_parameter(spec.name, _default_value(spec, n_joints), desc)
        except InvalidParameterTypeException as exc:
            given = _override_value(node, spec.name)
            raise ConfigError(prefix + spec.name,
                              f"expected {_type_word(desc.type)}, got {given!r} ({spec.doc()})") from exc
        except InvalidParameterValueException as exc:
            given = _override_value(node, spec.name)
            raise ConfigError(prefix + spec.name, f"value {given!r} out of range: {spec.doc()}") from exc


def _override_value(node: Node, name: str) -> Any:
    return parameter_overrides(node).get(name)


def read_values(node: Node, specs: Iterable[ParamSpec]) -> dict[str, Any]:
    """The node's current values of ``specs`` as a flat dict (unset required ones are left out).

    Arrays come back as lists, so the dict is what :func:`~hydro_common.params_file.node_params`
    gives for the same params file.
    """
    out: dict[str, Any] = {}
    for spec in specs:
        try:
            value = node.get_parameter(spec.name).value
        except ParameterUninitializedException:
            continue
        if value is None:
            continue
        out[spec.name] = list(value) if spec.is_array else value
    return out


def parameter_overrides(node: Node) -> dict[str, Any]:
    """The values given to this node on the command line and in params files (``name -> value``)."""
    # Private on purpose, and the only use: rclpy has no public accessor for a node's overrides (rclcpp
    # has NodeParametersInterface::get_parameter_overrides). Node merges the params files, the
    # ``-p`` arguments and the ``parameter_overrides`` argument into ``_parameter_overrides``; redoing
    # that from the raw arguments would parse rcl's command line a second time and could disagree
    # with it. The alternative, ``automatically_declare_parameters_from_overrides``, would declare a
    # misspelt name instead of letting us reject it. Missing attribute: no overrides.
    overrides = getattr(node, "_parameter_overrides", {})
    return {name: p.value for name, p in overrides.items()}


def check_unknown_overrides(node: Node, section: str = "") -> None:
    """Raise :class:`ConfigError` for an override that is no declared parameter of ``node``.

    Call it after declaring every parameter the node reads: what is left was misspelt, or is meant
    for another node (the core's ``parse_params`` rejects unknown keys the same way).
    """
    prefix = f"{section}." if section else ""
    for name in sorted(parameter_overrides(node)):
        if node.has_parameter(name) or name in ROS_BUILTIN_PARAMS or name.startswith("qos_overrides."):
            continue
        raise ConfigError(prefix + name, "unknown parameter (misspelt, or not used by this node)")


def declare_and_read(node: Node, specs: Iterable[ParamSpec], section: str,
                     runtime: Callable[[str], bool] | None = None, strict: bool = True) -> dict[str, Any]:
    """Declare ``specs`` (``joint_names`` first, so per-joint defaults get the right length), read them back.

    With ``strict``, an override that is no declared parameter of this node raises
    :class:`ConfigError` (as the core's ``parse_params`` rejects unknown keys): the plant and the
    controller read every key of the ``/**`` section, so anything else is misspelt. The values are
    not validated beyond their ROS type and scalar range here; the caller hands them to the core.
    """
    specs = list(specs)
    first = [s for s in specs if s.name == "joint_names"]
    n = None
    if first:  # before the per-joint defaults, which need the count: a missing or odd list is named as such
        declare_specs(node, first, None, runtime, section)
        given = {**parameter_overrides(node), **read_values(node, first)}
        n = check_joint_names(specs, given, section)
    declare_specs(node, specs, n, runtime, section)
    if strict:
        check_unknown_overrides(node, section)
    return read_values(node, specs)


def set_result(ok: bool, reason: str = "") -> SetParametersResult:
    """A ``SetParametersResult`` for an on-set-parameters callback."""
    return SetParametersResult(successful=ok, reason=reason)


def parameters_to_dict(params: Sequence[Parameter]) -> dict[str, Any]:
    """``{name: value}`` of a ``set_parameters`` request (arrays as lists)."""
    out: dict[str, Any] = {}
    for p in params:
        value = p.value
        out[p.name] = list(value) if isinstance(value, (list, tuple)) or hasattr(value, "tolist") else value
    return out


def describe_error(exc: BaseException) -> str:
    """One line for a startup failure: the ConfigError's ``key: message``, or the exception text."""
    if isinstance(exc, HydroError):
        return str(exc)
    return f"{type(exc).__name__}: {exc}"
