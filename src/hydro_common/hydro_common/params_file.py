"""Read ROS 2 params files (the ``node: ros__parameters: ...`` YAML layout) without ROS.

The in-process runner and the tests load the same files the nodes get with
``--ros-args --params-file``. Nested mappings become dotted names, as rcl does, and the
wildcard section ``/**`` applies to every node, with the node's own section taking precedence.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path
from typing import Any

import yaml

from hydro_common.errors import ConfigError

WILDCARD = "/**"


# libyaml's parser where PyYAML has it: 10x the pure-Python one (a params file took 50 ms, a sixth
# of a compiled hydro-sim run's start); the same safe constructor and resolver either way
class _Loader(getattr(yaml, "CSafeLoader", yaml.SafeLoader)):  # type: ignore[misc]
    """SafeLoader that also reads ``5.0e6`` (no exponent sign) as a float, as rcl does."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


def load_yaml(text: str) -> Any:
    """Parse YAML text as rcl reads a params file (``5.0e6`` is a float); raises ``yaml.YAMLError``."""
    return yaml.load(text, Loader=_Loader)


def flatten(tree: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Flatten nested mappings to ``{"a.b.c": value}`` as ROS 2 parameter names."""
    out: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten(value, name + "."))
        else:
            out[name] = value
    return out


def _yaml_error(exc: yaml.YAMLError) -> str:
    """One line for a YAML error: the problem and where (PyYAML's own text spans several lines)."""
    problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
    mark = getattr(exc, "problem_mark", None)
    where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
    return f"not valid YAML: {problem}{where}"


def _check_value(where: str, value: Any) -> None:
    """Refuse what rcl's params-file parser refuses or cannot type, so the node never gets that far."""
    if value is None:
        raise ConfigError(where, "has no value (null); give one, or delete the key")
    if isinstance(value, list):
        if not value:
            raise ConfigError(where, "is an empty list, which a ROS 2 params file cannot type; delete the key")
        kinds = set()
        for item in value:
            if isinstance(item, (list, dict)) or item is None:
                raise ConfigError(where, f"a list entry must be a single value, got {item!r}")
            kinds.add(type(item))
        if kinds == {int, float}:
            raise ConfigError(where, f"mixes integers and decimals {value!r}; write every entry with a "
                              "decimal point (1.0, not 1)")
        if len(kinds) > 1:
            raise ConfigError(where, f"mixes value types {value!r}; a list holds one type")


def read_params_file(path: str | Path) -> dict[str, dict[str, Any]]:
    """Return ``{node_name: {dotted_param: value}}`` for every section of a params file.

    Raises :class:`ConfigError` (its key names the file, and the section or parameter) when the file
    is missing, not UTF-8 text, not YAML, not in params-file form, or holds a value rcl would refuse
    (a null, an empty or mixed list).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(str(path), f"cannot read params file: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(str(path), f"not a params file: not UTF-8 text (byte {exc.start})") from exc
    try:
        doc = load_yaml(text)
    except yaml.YAMLError as exc:
        raise ConfigError(str(path), _yaml_error(exc)) from exc
    if not isinstance(doc, dict) or not doc:
        raise ConfigError(str(path), "a params file is a mapping of node names to 'ros__parameters'")
    sections: dict[str, dict[str, Any]] = {}
    for node, body in doc.items():
        if not isinstance(body, dict) or "ros__parameters" not in body:
            raise ConfigError(f"{path}: {node}", "section has no 'ros__parameters' mapping")
        params = body["ros__parameters"]
        if not isinstance(params, dict):
            raise ConfigError(f"{path}: {node}.ros__parameters", "must be a mapping")
        flat = flatten(params)
        for key, value in flat.items():
            _check_value(f"{path}: {node}.{key}", value)
        sections[str(node)] = flat
    return sections


def node_params(sections: dict[str, dict[str, Any]], node: str) -> dict[str, Any]:
    """Parameters a node named ``node`` receives: the ``/**`` section overlaid by its own."""
    merged = dict(sections.get(WILDCARD, {}))
    for name in (node, "/" + node):
        merged.update(sections.get(name, {}))
    return merged


def parse_override(text: str) -> tuple[str, str, Any]:
    """``NODE.NAME=VALUE`` (a command line's ``--set``) as ``(node, dotted name, value)``.

    ``VALUE`` is read as a params file would read it (``[25.0, 25.0, 25.0]`` is a list of floats);
    raises :class:`ConfigError` naming the argument when it is not of that form or rcl would refuse
    the value.
    """
    key, sep, raw = text.partition("=")
    node, dot, name = key.strip().partition(".")
    if not sep or not dot or not node or not name or not raw.strip():
        raise ConfigError(f"--set {text}", "expected NODE.NAME=VALUE, e.g. controller.nn1.width=1.0")
    try:
        value = load_yaml(raw)
    except yaml.YAMLError as exc:
        raise ConfigError(f"--set {text}", _yaml_error(exc)) from exc
    if isinstance(value, dict):
        raise ConfigError(f"--set {text}", "the value must be a single value or a list, not a mapping")
    _check_value(f"--set {text}", value)
    return node, name, value


def add_override_argument(parser: argparse.ArgumentParser) -> None:
    """The ``--set NODE.NAME=VALUE`` option (repeatable) of the tools that read a params file;
    :func:`read_with_overrides` applies it."""
    parser.add_argument("--set", action="append", default=[], metavar="NODE.NAME=VALUE",
                        help="replace one parameter of the params file, e.g. controller.nn1.width=1.0 (repeatable)")


def read_with_overrides(path: str | Path, overrides: list[str]) -> dict[str, dict[str, Any]]:
    """The params file at ``path`` (:func:`read_params_file`) with ``overrides`` (``--set``) applied."""
    return apply_overrides(read_params_file(path), overrides)


def apply_overrides(sections: dict[str, dict[str, Any]], overrides: list[str]) -> dict[str, dict[str, Any]]:
    """``sections`` with each ``NODE.NAME=VALUE`` of ``overrides`` (:func:`parse_override`) set."""
    out = {node: dict(values) for node, values in sections.items()}
    for text in overrides:
        node, name, value = parse_override(text)
        out.setdefault(node, {})[name] = value
    return out
