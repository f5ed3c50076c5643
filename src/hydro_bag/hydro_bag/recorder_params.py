"""The recorder node's parameters: declared, read and checked."""

from __future__ import annotations

from dataclasses import dataclass, field

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter

from hydro_bag.bagtopics import CONTRACT_TOPICS, MAX_MESSAGE_BYTES
from hydro_bag.recorder import STORAGES
from hydro_common.errors import ConfigError
from hydro_common.params import REQUIRED, ParamSpec, parse_params

__all__ = ["RECORDER_SPECS", "RecorderConfig", "declare_recorder_params"]

RECORDER_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("bag", str, "output bag folder (created; must not exist unless overwrite)"),
    ParamSpec("storage", str, "rosbag2 storage plugin", choices=tuple(STORAGES), default="mcap"),
    ParamSpec("overwrite", bool, "replace an existing bag at the output folder", default=False),
    ParamSpec("flush_interval", float, "hand written messages to the OS at least this often", "s", low=0.0,
              default=0.5),
    ParamSpec("queue_depth", int, "keep-last depth of every subscription; 0 keeps all (nothing dropped while "
              "the recorder catches up)", low=0, default=0),
    ParamSpec("status_period", float, "period of the ~/status messages", "s", low=0.0, low_open=True,
              default=1.0),
    ParamSpec("max_message_bytes", int, "a message larger than this is dropped, counted (~/status ``oversized``) "
              "and never written (a flood kept nothing); 0: no bound. Raise it to record large messages, "
              "e.g. point clouds", "bytes", low=0, default=MAX_MESSAGE_BYTES),
    ParamSpec("nice", int, "raise the process's niceness by this much (the stack gets the CPU first; but a "
              "starved recorder loses what shallow publisher queues drop)", low=0, high=19, default=0),
)

_PARAM_TYPES = {str: Parameter.Type.STRING, float: Parameter.Type.DOUBLE, int: Parameter.Type.INTEGER,
                bool: Parameter.Type.BOOL}


@dataclass(frozen=True)
class RecorderConfig:
    """The recorder's parameters, checked (:data:`RECORDER_SPECS`, ``topics`` and ``custom_data``)."""

    bag: str
    storage: str
    overwrite: bool
    flush_interval: float
    queue_depth: int
    status_period: float
    max_message_bytes: int
    nice: int
    #: Topics to record, as given (relative names resolve in the node's namespace).
    topics: list[str] = field(default_factory=list)
    #: ``custom_data`` of the bag's metadata.yaml: ``recorded_by`` and the ``key=value`` entries given.
    custom_data: dict[str, str] = field(default_factory=dict)


def declare_recorder_params(node: Node) -> RecorderConfig:
    """Declare the recorder's parameters on ``node`` and read them.

    ``bag`` (output folder, required), ``topics`` (default: every topic of docs/interfaces.md;
    relative names resolve in the node's namespace; a topic outside the contract is subscribed once
    a publisher shows its type), ``storage`` (``mcap`` | ``sqlite3``), ``overwrite``,
    ``flush_interval`` [s], ``queue_depth``, ``max_message_bytes``, ``custom_data`` (``key=value``
    strings for metadata.yaml), ``status_period`` [s], ``nice``.

    Args:
        node: The recorder node, its parameters not declared yet.

    Raises:
        ConfigError: A parameter is missing, of the wrong type or out of range.
    """
    values = {}
    for spec in RECORDER_SPECS:
        descriptor = ParameterDescriptor(description=spec.doc())
        initial = _PARAM_TYPES[spec.kind] if spec.default is REQUIRED else spec.default
        try:
            node.declare_parameter(spec.name, initial, descriptor)
        except (InvalidParameterTypeException, InvalidParameterValueException) as exc:
            raise ConfigError(f"{node.get_name()}.{spec.name}", f"{exc} ({spec.doc()})") from exc
        param = node.get_parameter_or(spec.name)
        if param.type_ != Parameter.Type.NOT_SET:
            values[spec.name] = param.value
    node.declare_parameter("topics", list(CONTRACT_TOPICS),
                           ParameterDescriptor(description="topics to record (relative names resolve "
                                                           "in the node's namespace)"))
    node.declare_parameter("custom_data", Parameter.Type.STRING_ARRAY,
                           ParameterDescriptor(description="key=value entries for metadata.yaml custom_data"))
    p = parse_params(RECORDER_SPECS, values, section=node.get_name())
    topics = [str(t) for t in node.get_parameter("topics").value]
    if not topics or any(not t for t in topics):
        raise ConfigError(f"{node.get_name()}.topics", f"expected a list of topic names, got {topics!r}")
    custom = {"recorded_by": "hydro_bringup recorder_node"}
    for entry in node.get_parameter_or("custom_data", Parameter("custom_data", value=[])).value:
        key, sep, value = str(entry).partition("=")
        if not sep or not key:
            raise ConfigError(f"{node.get_name()}.custom_data", f"expected key=value, got {entry!r}")
        custom[key] = value
    return RecorderConfig(p["bag"], p["storage"], p["overwrite"], p["flush_interval"], p["queue_depth"],
                          p["status_period"], p["max_message_bytes"], p["nice"], topics, custom)
