"""Who sent a message: the publisher GID of each message a subscription takes, and a check against the graph.

rclpy's ``MessageInfo`` carries no publisher GID in Jazzy, though rcl's ``rmw_message_info_t`` has it.
:class:`SourcedTake` takes a raw subscription's messages through rcl itself
(``rcl_take_serialized_message``, with ctypes, on the subscription's own handle), so each comes with
the GID of the writer that sent it; :class:`~hydro_ros.executor.LeanExecutor` uses it for a
subscription that has one attached (:func:`attach`). :class:`PublisherCheck` tells whether a GID is a
publisher of the topic in a given node, from the graph (``get_publishers_info_by_topic``, whose
``endpoint_gid`` is the same 16 bytes). A publisher the graph does not name yet is neither admitted
nor refused: the caller holds its messages until it is named. DDS security (SROS2) is what would
keep a stray node of the same name out; this check keeps out every other node.
"""

from __future__ import annotations

import ctypes
import time
from collections.abc import Callable, Iterable
from typing import Any

from rclpy.exceptions import InvalidHandle
from rclpy.node import Node
from rclpy.subscription import Subscription

from hydro_common.errors import ConfigError
from hydro_common.params import ParamSpec

#: The node whose samples a loop node reads: ``joint_states``, ``actuator_pressures``, ``valve_states``,
#: ``plant/time_reference`` (the controller; the trajectory's time reference too).
PLANT_SOURCE = ParamSpec("sources.plant", str, "the node whose joint_states, actuator_pressures, valve_states and "
                         "plant/time_reference are read (by publisher, in any namespace); another node's are dropped "
                         "and counted (reason foreign_publisher); empty: any publisher", default="plant")
#: The node whose ``reference`` the controller reads.
TRAJECTORY_SOURCE = ParamSpec("sources.trajectory", str, "the node whose reference points are read; another node's "
                              "are dropped and counted (reason foreign_publisher); empty: any publisher",
                              default="trajectory")

#: rmw's GID size (``RMW_GID_STORAGE_SIZE`` of Jazzy)
GID_SIZE = 16
#: What the graph names an endpoint whose node it has not discovered yet.
UNKNOWN = "_NODE_NAME_UNKNOWN_"
#: Seconds between two looks at the graph for a GID it did not know.
LOOK_PERIOD = 0.05
_RET_OK = 0
#: Bytes of take buffer a subscription keeps between messages (a loop message is a few hundred).
KEEP_BUFFER = 65536
_RET_TAKE_FAILED = 401  # RCL_RET_SUBSCRIPTION_TAKE_FAILED: nothing to take


class _Gid(ctypes.Structure):
    _fields_ = [("implementation_identifier", ctypes.c_char_p), ("data", ctypes.c_uint8 * GID_SIZE)]


class _MessageInfo(ctypes.Structure):  # rmw_message_info_t
    _fields_ = [("source_timestamp", ctypes.c_int64), ("received_timestamp", ctypes.c_int64),
                ("publication_sequence_number", ctypes.c_uint64), ("reception_sequence_number", ctypes.c_uint64),
                ("publisher_gid", _Gid), ("from_intra_process", ctypes.c_bool)]


class _Allocator(ctypes.Structure):  # rcutils_allocator_t
    _fields_ = [("allocate", ctypes.c_void_p), ("deallocate", ctypes.c_void_p), ("reallocate", ctypes.c_void_p),
                ("zero_allocate", ctypes.c_void_p), ("state", ctypes.c_void_p)]


class _Bytes(ctypes.Structure):  # rcutils_uint8_array_t (rcl_serialized_message_t)
    _fields_ = [("buffer", ctypes.POINTER(ctypes.c_uint8)), ("buffer_length", ctypes.c_size_t),
                ("buffer_capacity", ctypes.c_size_t), ("allocator", _Allocator)]


class SourceUnavailableError(OSError):
    """rcl or rcutils could not be reached through ctypes (not the libraries rclpy runs on)."""


_libs: tuple[Any, Any] | None = None


def _libraries() -> tuple[Any, Any]:
    """librcl and librcutils as rclpy loaded them (found by name among the loaded libraries)."""
    global _libs
    if _libs is None:
        try:
            rcl, rcutils = ctypes.CDLL("librcl.so"), ctypes.CDLL("librcutils.so")
        except OSError as exc:
            raise SourceUnavailableError(f"rcl is not reachable through ctypes: {exc}") from exc
        rcutils.rcutils_get_default_allocator.restype = _Allocator
        rcutils.rcutils_uint8_array_init.argtypes = [ctypes.POINTER(_Bytes), ctypes.c_size_t,
                                                     ctypes.POINTER(_Allocator)]
        rcutils.rcutils_uint8_array_fini.argtypes = [ctypes.POINTER(_Bytes)]
        rcl.rcl_take_serialized_message.argtypes = [ctypes.c_void_p, ctypes.POINTER(_Bytes),
                                                    ctypes.POINTER(_MessageInfo), ctypes.c_void_p]
        _libs = (rcl, rcutils)
    return _libs


class SourcedTake:
    """Takes one message of a raw subscription with its publisher's GID: ``(cdr_bytes, gid)`` or None;
    with ``received``, ``(cdr_bytes, gid, received_ns)`` (the middleware's reception time, system clock)."""

    def __init__(self, subscription: Subscription, received: bool = False) -> None:
        self._received = received
        self._rcl, rcutils = _libraries()
        self._sub = subscription
        self._buffer = _Bytes()
        allocator = rcutils.rcutils_get_default_allocator()
        if rcutils.rcutils_uint8_array_init(ctypes.byref(self._buffer), 0, ctypes.byref(allocator)) != _RET_OK:
            raise SourceUnavailableError("rcutils_uint8_array_init failed")
        self._fini = rcutils.rcutils_uint8_array_fini
        self._init = rcutils.rcutils_uint8_array_init
        self._allocator = allocator
        self._info = _MessageInfo()

    def __call__(self) -> tuple[bytes, bytes] | tuple[bytes, bytes, int] | None:
        buf, info = self._buffer, self._info
        try:
            with self._sub.handle:  # the handle stays valid for the call (as rclpy's own take holds it)
                ret = self._rcl.rcl_take_serialized_message(self._sub.handle.pointer, ctypes.byref(buf),
                                                            ctypes.byref(info), None)
        except InvalidHandle:  # destroyed by a callback of the same wake (the executor still had it ready)
            return None
        if ret != _RET_OK:
            if ret == _RET_TAKE_FAILED:
                return None
            raise SourceUnavailableError(f"rcl_take_serialized_message returned {ret}")
        data, gid = ctypes.string_at(buf.buffer, buf.buffer_length), bytes(info.publisher_gid.data)
        if buf.buffer_capacity > KEEP_BUFFER:  # an oversized message: its buffer is not kept (a flood's would be)
            self._fini(ctypes.byref(buf))
            self._init(ctypes.byref(buf), 0, ctypes.byref(self._allocator))
        return (data, gid, int(info.received_timestamp)) if self._received else (data, gid)

    def __del__(self) -> None:
        fini = getattr(self, "_fini", None)
        if fini is not None:
            fini(ctypes.byref(self._buffer))


def attach(subscription: Subscription, received: bool = False) -> bool:
    """Have :class:`~hydro_ros.executor.LeanExecutor` take ``subscription``'s messages with their publisher's
    GID: its callback then gets ``(cdr_bytes, gid)``, with ``received`` ``(cdr_bytes, gid, received_ns)``.
    False (nothing changed) where rcl is not reachable."""
    try:
        subscription.sourced_take = SourcedTake(subscription, received)  # type: ignore[attr-defined]
    except SourceUnavailableError:
        return False
    return True


class PublisherCheck:
    """Is a GID a publisher of ``topic`` in one of ``nodes`` (``/plant``, or ``plant`` in any namespace)?

    :meth:`admit` answers True or False from the graph, looked at again (at most every
    :data:`LOOK_PERIOD`) for a GID it has not seen; None while the graph has the GID but not yet its
    node's name (or not the GID at all, for at most ``grace`` seconds after it was first seen).
    """

    def __init__(self, node: Node, topic: str, nodes: Iterable[str], grace: float = 5.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._node = node
        self.topic = topic
        self.nodes = {n.strip("/") for n in nodes}
        self._grace = grace
        self._clock = clock
        self._verdict: dict[bytes, bool] = {}
        self._named: dict[bytes, str] = {}
        self._first_seen: dict[bytes, float] = {}
        self._looked = -1.0
        self.strangers: dict[str, int] = {}  # refused messages by the sender's node name
        self.last_refused: dict[str, float] = {}  # when each sender was last refused (the clock's seconds)

    def _look(self) -> None:
        self._looked = self._clock()
        for info in self._node.get_publishers_info_by_topic(self.topic):
            gid = bytes(info.endpoint_gid)[:GID_SIZE]
            if info.node_name and UNKNOWN not in info.node_name:
                self._named[gid] = f"{info.node_namespace.rstrip('/')}/{info.node_name}"

    def admit(self, gid: bytes) -> bool | None:
        verdict = self._verdict.get(gid)
        if verdict is not None:
            return verdict
        now = self._clock()
        self._first_seen.setdefault(gid, now)
        if gid not in self._named and now - self._looked >= LOOK_PERIOD:
            self._look()
        name = self._named.get(gid)
        if name is None:
            if now - self._first_seen[gid] < self._grace:
                return None
            name = "(a publisher the graph does not name)"
            verdict = False
        else:
            verdict = name.rsplit("/", 1)[-1] in self.nodes or name.strip("/") in self.nodes
        self._verdict[gid] = verdict
        if not verdict:
            self._node.get_logger().warning(f"{self.topic}: messages from {name} are ignored (only "
                                            f"{', '.join(sorted(self.nodes))} is read)")
        return verdict

    def name_of(self, gid: bytes) -> str:
        """The node that publishes with ``gid``, as the graph named it."""
        return self._named.get(gid, "(unnamed)")

    def refused(self, gid: bytes) -> None:
        """Count one refused message of ``gid``."""
        name = self.name_of(gid)
        self.strangers[name] = self.strangers.get(name, 0) + 1
        self.last_refused[name] = self._clock()

    def recent_strangers(self) -> dict[str, int]:
        """The senders refused within the last :data:`INTRUDER_MEMORY` seconds, with their refused counts."""
        now = self._clock()
        return {name: n for name, n in self.strangers.items() if now - self.last_refused[name] < INTRUDER_MEMORY}


#: Seconds a refused sender stays named in the node's diagnostics (at ERROR) after its last message.
INTRUDER_MEMORY = 2.0

#: Messages kept per publisher the graph does not name yet (the oldest go first).
MAX_HELD = 1000


class SourceFilter:
    """The callback of a raw subscription (:func:`attach`) that hands on only what ``nodes`` published.

    ``handle`` gets the CDR bytes of each message a publisher of ``nodes`` sent; a stranger's are
    counted (:attr:`PublisherCheck.strangers`), passed to ``refuse`` by the sender's name, and never
    handled. A publisher the graph does not name yet has its messages held (up to
    :data:`MAX_HELD`, none over :data:`KEEP_BUFFER` bytes: those go to ``handle``, whose size bound
    drops them) until it is named: :meth:`release_held`, called with the next message and by
    the node's timer. Without a GID (rcl not reachable) every message is handled.
    """

    def __init__(self, node: Node, topic: str, nodes: Iterable[str], handle: Callable[[bytes], None],
                 refuse: Callable[[str], None] | None = None) -> None:
        self.check = PublisherCheck(node, topic, nodes)
        self._handle = handle
        self._refuse = refuse
        self.held: dict[bytes, list[bytes]] = {}

    def __call__(self, msg: bytes, source: Any) -> None:
        if not isinstance(source, bytes):  # rclpy's MessageInfo (rcl not reachable): no GID to check
            self._handle(msg)
            return
        verdict = self.check.admit(source)
        if verdict is None:  # the graph does not name the sender yet: held until it does
            if len(msg) > KEEP_BUFFER:  # no loop message is this large: the handler drops it for its size
                self._handle(msg)
                return
            held = self.held.setdefault(source, [])
            held.append(msg)
            if len(held) > MAX_HELD:
                del held[0]
            return
        if self.held:
            self.release_held()
        if verdict:
            self._handle(msg)
        else:
            self._refused(source)

    def release_held(self) -> None:
        """Handle or refuse the messages held while their sender was not named yet, as far as it is now."""
        for gid in list(self.held):
            verdict = self.check.admit(gid)
            if verdict is None:
                continue
            for msg in self.held.pop(gid):
                if verdict:
                    self._handle(msg)
                else:
                    self._refused(gid)

    def _refused(self, gid: bytes) -> None:
        self.check.refused(gid)
        if self._refuse is not None:
            self._refuse(self.check.name_of(gid))


class SourcedSubscriptions:
    """A node's raw subscriptions whose messages are handed on only from their source node (each a
    :class:`SourceFilter`); :meth:`release_held` (the node's timer) takes what was held meanwhile.

    ``parameter`` names the node's source parameters in the error when rcl is not reachable.
    """

    def __init__(self, node: Node, parameter: str) -> None:
        self._node = node
        self._parameter = parameter
        self.filters: list[SourceFilter] = []

    def create(self, msg_type: Any, topic: str, handle: Callable[[bytes], None], profile: Any, source: str,
               refuse: Callable[[str], None]) -> Subscription:
        """A raw subscription whose messages go to ``handle`` if the node ``source`` published them; another
        node's go to ``refuse`` by its name. Empty ``source``: every publisher's go to ``handle``.

        Raises:
            ConfigError: rcl is not reachable, so senders cannot be told apart (``source`` not empty).
        """
        if not source:
            return self._node.create_subscription(msg_type, topic, handle, profile, raw=True)
        check = SourceFilter(self._node, topic, (source,), handle, refuse)
        callback: Any = check  # two parameters: the executor passes the publisher's GID
        sub = self._node.create_subscription(msg_type, topic, callback, profile, raw=True)
        if not attach(sub):
            raise ConfigError(self._parameter, "rcl is not reachable through ctypes: the node cannot tell who "
                              "sent a message; set it empty to read any publisher")
        self.filters.append(check)
        return sub

    def intruders(self) -> dict[str, dict[str, int]]:
        """Per topic, the other nodes refused within the last :data:`INTRUDER_MEMORY` seconds, with the
        messages refused from each."""
        found = {check.check.topic: check.check.recent_strangers() for check in self.filters}
        return {topic: senders for topic, senders in found.items() if senders}

    def release_held(self) -> None:
        """Take the messages held while the graph did not name their publisher yet."""
        for source in self.filters:
            if source.held:
                source.release_held()


def describe_intruders(intruders: dict[str, dict[str, int]]) -> str:
    """``topic from /node (N refused); ...`` for a node's ERROR status and its ``foreign_publishers``."""
    return "; ".join(f"{topic} from {', '.join(f'{name} ({n} refused)' for name, n in sorted(senders.items()))}"
                     for topic, senders in sorted(intruders.items()))
