"""Read ROS 2 params files (the ``node: ros__parameters: ...`` YAML layout) without ROS.

The in-process runner and the tests load the same files the nodes get with
``--ros-args --params-file``. Nested mappings become dotted names, as rcl does, and the
wildcard section ``/**`` applies to every node, with the node's own section taking precedence.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import yaml

from hydro_common.errors import ConfigError

WILDCARD = "/**"


class _Loader(yaml.SafeLoader):
    """SafeLoader that also reads ``5.0e6`` (no exponent sign) as a float, as rcl does."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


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


def read_params_file(path: str | Path) -> dict[str, dict[str, Any]]:
    """Return ``{node_name: {dotted_param: value}}`` for every section of a params file.

    Raises :class:`ConfigError` when the file is missing, not YAML, or not in params-file form.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(str(path), f"cannot read params file: {exc.strerror}") from exc
    try:
        doc = yaml.load(text, Loader=_Loader)
    except yaml.YAMLError as exc:
        raise ConfigError(str(path), f"not valid YAML: {exc}") from exc
    if not isinstance(doc, dict):
        raise ConfigError(str(path), "a params file is a mapping of node names to 'ros__parameters'")
    sections: dict[str, dict[str, Any]] = {}
    for node, body in doc.items():
        if not isinstance(body, dict) or "ros__parameters" not in body:
            raise ConfigError(f"{node}", "section has no 'ros__parameters' mapping")
        params = body["ros__parameters"]
        if not isinstance(params, dict):
            raise ConfigError(f"{node}.ros__parameters", "must be a mapping")
        sections[str(node)] = flatten(params)
    return sections


def node_params(sections: dict[str, dict[str, Any]], node: str) -> dict[str, Any]:
    """Parameters a node named ``node`` receives: the ``/**`` section overlaid by its own."""
    merged = dict(sections.get(WILDCARD, {}))
    for name in (node, "/" + node):
        merged.update(sections.get(name, {}))
    return merged


def load_node_params(path: str | Path, node: str) -> dict[str, Any]:
    """Shorthand for ``node_params(read_params_file(path), node)``."""
    return node_params(read_params_file(path), node)
