"""Python classes of ROS 2 message types named as bags name them (``sensor_msgs/msg/JointState``)."""

from __future__ import annotations

import importlib
from typing import Any

from hydro_common.errors import UnknownMessageTypeError


def message_class(msgtype: str) -> Any:
    """The rclpy message class of ``pkg/msg/Name`` (also accepts ``pkg/Name``).

    Raises :class:`UnknownMessageTypeError` if the name is malformed or its package is not installed.
    """
    parts = msgtype.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or not all(parts) or parts[1] != "msg":
        raise UnknownMessageTypeError(msgtype, "expected a name like sensor_msgs/msg/JointState")
    package, _, name = parts
    try:
        module = importlib.import_module(f"{package}.msg")
    except ImportError as exc:
        raise UnknownMessageTypeError(msgtype, f"package {package} is not installed ({exc})") from exc
    cls = getattr(module, name, None)
    if cls is None:
        raise UnknownMessageTypeError(msgtype, f"{package}.msg has no {name}")
    return cls
