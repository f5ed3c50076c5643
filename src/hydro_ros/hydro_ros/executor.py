"""A lean single-threaded executor for the hydro nodes (a drop-in for what they use of rclpy's).

rclpy's ``SingleThreadedExecutor`` rebuilds its wait set from every entity of every node on each
wake, wraps every callback in a ``Task`` and triggers its own guard condition around each one, so
each callback costs a second wake: on this 2-core machine that is 200-300 us per wake, more than a
plant step or a controller update. :class:`LeanExecutor` keeps the entity lists and the entered
handles between wakes (rebuilt when a node adds or removes an entity), takes every ready entity of
a wake in one pass, drains ready subscriptions and calls the callbacks directly. Services, clients
and waitables (parameter requests, QoS events) are waited on at most every ``SLOW_PERIOD``. A
subscription marked with :func:`make_passive` is never waited on: it is drained at every wake.

It serves subscriptions, timers, services (the parameter services), clients, guard conditions and
waitables (QoS event handlers). Callbacks run one at a time, so callback groups need no checking;
coroutine callbacks must finish without awaiting (none of the hydro callbacks is a coroutine). A
callback that raises propagates out of :meth:`spin_once`, as with rclpy's executors.

It is kept because it wins on the loop (measured against rclpy's executors: docs/journal, entry
2026-12-24-the-start-and-the-type-lookup). rclpy has no public API for an executor's wait (its own
executors use the same C-extension ``WaitSet`` and entity handles through ``rclpy.impl``), so those
private parts are used where marked; the entity lists come from the nodes' public properties.
"""

from __future__ import annotations

import inspect
import time
from collections.abc import Callable
from contextlib import ExitStack, suppress
from typing import Any

import rclpy.logging
from rclpy.context import Context
from rclpy.exceptions import InvalidHandle
from rclpy.executors import ExternalShutdownException
from rclpy.guard_condition import GuardCondition
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy  # private: see above
from rclpy.node import Node
from rclpy.signals import SignalHandlerGuardCondition
from rclpy.subscription import Subscription
from rclpy.utilities import get_default_context

from hydro_ros.handoff import context_topics

#: Messages taken from one ready subscription per wake before the others get their turn.
DRAIN_LIMIT = 64
#: The request queue of a service (rmw's services default, keep-last 10), where its QoS does not say.
SERVICE_QUEUE_DEPTH = 10
#: Messages taken from one passive subscription per wake (its whole history, in practice).
PASSIVE_DRAIN_LIMIT = 10_000
#: Services, clients and waitables (the parameter services, QoS event handlers) are waited on at
#: most this often [s]: every entity in a wait set costs on each wake, and these are rarely ready.
SLOW_PERIOD = 0.05


def _queue_depth(service: Any) -> int:
    """The requests ``service`` queues (its QoS depth)."""
    profile = getattr(service, "qos_profile", None)
    return int(getattr(profile, "depth", SERVICE_QUEUE_DEPTH) or SERVICE_QUEUE_DEPTH)


def _note_full_queue(service: Any, taken: int, depth: int) -> None:
    """A service whose queue was full at a look (keep-last: a burst's later requests were lost, and the
    middleware says nothing): counted on the service (``hydro_full_queue``) and warned about."""
    if taken < depth:
        return
    service.hydro_full_queue = getattr(service, "hydro_full_queue", 0) + 1
    rclpy.logging.get_logger("executor").warning(
        f"{service.srv_name}: {taken} requests at once filled its queue ({depth}): requests beyond it were lost "
        "unanswered; a client should wait for each answer", throttle_duration_sec=1.0)


def make_passive(subscription: Subscription) -> Subscription:
    """Take ``subscription``'s messages at every wake of the executor, but never wake for them.

    For a topic that only informs another one's handling, such as the controller's ``valve_states``
    hold tracking in realtime (a message per period, wanted only when a sample is answered). A
    wake costs 100-120 us of CPU on this machine (docs/realtime.md, "The floor"); a take that finds nothing, a
    few. Passive subscriptions are drained before the ready ones, so what they inform is current.
    Their history must hold what comes between two wakes.
    """
    subscription.hydro_passive = True  # type: ignore[attr-defined]
    return subscription


def _finish(result: Any) -> Any:
    """Run a coroutine that does not await to its end; return plain values as they are."""
    if not inspect.iscoroutine(result):
        return result
    try:
        result.send(None)
    except StopIteration as stop:
        return stop.value
    result.close()
    raise RuntimeError("LeanExecutor runs callbacks that do not await; this one awaited")


class LeanExecutor:
    """Single-threaded executor: ``add_node``, ``spin_once``, ``spin``, ``spin_until``, ``shutdown``."""

    def __init__(self, context: Context | None = None) -> None:
        self._context = get_default_context() if context is None else context
        self._nodes: list[Node] = []
        self._guard = GuardCondition(callback=None, callback_group=None, context=self._context)
        self._sigint = SignalHandlerGuardCondition(self._context)
        self._signature: tuple[int, ...] | None = None
        self._stack = ExitStack()
        self._wait_set: Any = None
        self._subs: list[Subscription] = []
        self._passive: list[Subscription] = []  # make_passive: taken at every wake, never waited on
        self._timers: list[Any] = []
        self._services: list[Any] = []
        self._clients: list[Any] = []
        self._guards: list[GuardCondition] = []
        self._waitables: list[Any] = []
        self._is_shutdown = False
        self._dirty = True
        self._next_slow = 0.0
        # the in-process hand-offs (hydro_ros.handoff), run after each wake's callbacks without a wake of their own
        self._local = context_topics(self._context)
        self._local.drained_by_executor = True

    # -- nodes -------------------------------------------------------------------------------
    @property
    def context(self) -> Context:
        return self._context

    def add_node(self, node: Node) -> bool:
        if node in self._nodes:
            return False
        self._nodes.append(node)
        # rclpy's Node asks its executor to wake() when entities change; Node.executor is typed as rclpy's
        # Executor class, of which LeanExecutor provides the part Node calls (wake)
        node.executor = self  # type: ignore[assignment]
        self.wake()
        return True

    def remove_node(self, node: Node) -> None:
        if node in self._nodes:
            self._nodes.remove(node)
            self.wake()

    def get_nodes(self) -> list[Node]:
        return list(self._nodes)

    def wake(self) -> None:
        """Interrupt a wait (entities were added or removed): the next wake rebuilds the wait set."""
        self._dirty = True
        with suppress(InvalidHandle):
            self._guard.trigger()

    # -- the wait set --------------------------------------------------------------------------
    def _entity_signature(self) -> tuple[int, ...]:
        ids: list[int] = []
        for node in self._nodes:
            lists: tuple[list[Any], ...] = (list(node.subscriptions), list(node.timers), list(node.services),
                                            list(node.clients), list(node.guards))
            for entities in lists:
                ids.extend(id(e) for e in entities)
                ids.append(-1)
            ids.extend(id(w) for w in node.waitables)
            ids.append(-2)
        return tuple(ids)

    def _rebuild(self) -> None:
        self._stack.close()
        self._stack = ExitStack()
        subs: list[Any] = []
        timers: list[Any] = []
        services: list[Any] = []
        clients: list[Any] = []
        guards: list[Any] = []
        waitables: list[Any] = []
        for node in self._nodes:
            subs += node.subscriptions
            timers += node.timers
            services += node.services
            clients += node.clients
            guards += node.guards
            waitables += list(node.waitables)
        entered: list[list[Any]] = [[], [], [], [], []]
        kinds: tuple[list[Any], ...] = (subs, timers, services, clients, guards)
        for target, entities in zip(entered, kinds, strict=True):
            for entity in entities:
                try:
                    self._stack.enter_context(entity.handle)
                except InvalidHandle:
                    continue
                target.append(entity)
        subs_entered, self._timers, self._services, self._clients, self._guards = entered
        self._passive = [sub for sub in subs_entered if getattr(sub, "hydro_passive", False)]
        self._subs = [sub for sub in subs_entered if not getattr(sub, "hydro_passive", False)]
        self._waitables = []
        events = 0
        extra_subs = extra_gcs = extra_timers = extra_clients = extra_services = 0
        for waitable in waitables:
            try:
                self._stack.enter_context(waitable)
            except InvalidHandle:
                continue
            n = waitable.get_num_entities()
            events += n.num_events
            extra_subs += n.num_subscriptions
            extra_gcs += n.num_guard_conditions
            extra_timers += n.num_timers
            extra_clients += n.num_clients
            extra_services += n.num_services
            self._waitables.append(waitable)
        self._stack.enter_context(self._guard.handle)
        self._stack.enter_context(self._sigint.handle)
        # typed Optional because it is None before init(); a context an executor spins is initialised
        self._stack.enter_context(self._context.handle)  # type: ignore[arg-type]
        # private: rclpy has no public wait set (its own executors build this one)
        self._wait_set = _rclpy.WaitSet(
            len(self._subs) + extra_subs, len(self._guards) + 2 + extra_gcs, len(self._timers) + extra_timers,
            len(self._clients) + extra_clients, len(self._services) + extra_services, events,
            self._context.handle)

    # -- spinning ----------------------------------------------------------------------------
    def spin_once(self, timeout_sec: float | None = None) -> None:
        """Wait for work (at most ``timeout_sec``; forever if None) and do all of it that is ready."""
        if self._is_shutdown:
            return
        if not self._context.ok():
            raise ExternalShutdownException()
        if self._dirty:
            self._dirty = False
            signature = self._entity_signature()
            if signature != self._signature:
                self._rebuild()
                self._signature = signature
        ws = self._wait_set
        ws.clear_entities()
        for sub in self._subs:
            ws.add_subscription(sub.handle)
        for gc in self._guards:
            ws.add_guard_condition(gc.handle)
        ws.add_guard_condition(self._guard.handle)
        ws.add_guard_condition(self._sigint.handle)
        for tmr in self._timers:
            ws.add_timer(tmr.handle)
        timeout_ns = -1 if timeout_sec is None or timeout_sec < 0 else int(timeout_sec * 1e9)
        now = time.monotonic()
        slow = now >= self._next_slow
        if slow:
            self._next_slow = now + SLOW_PERIOD
            for cli in self._clients:
                ws.add_client(cli.handle)
            for srv in self._services:
                ws.add_service(srv.handle)
            for waitable in self._waitables:
                waitable.add_to_wait_set(ws)
        else:  # do not sleep past the next look at the slow entities
            until_slow = int((self._next_slow - now) * 1e9) + 1
            timeout_ns = until_slow if timeout_ns < 0 else min(timeout_ns, until_slow)
        # private from here on: waiting, the ready handles and take_message / call_timer /
        # service_take_request / take_response are the C extension's, as in rclpy's executors
        ws.wait(timeout_ns)
        if not self._context.ok():
            raise ExternalShutdownException()
        subs_ready = ws.get_ready_entities("subscription")
        timers_ready = ws.get_ready_entities("timer")
        guards_ready = ws.get_ready_entities("guard_condition")
        services_ready = ws.get_ready_entities("service") if slow else None
        clients_ready = ws.get_ready_entities("client") if slow else None
        ready_waitables = [w for w in self._waitables if w.is_ready(ws)] if slow else []

        for sub in self._passive:
            self._take_subscription(sub, PASSIVE_DRAIN_LIMIT)
        if subs_ready:
            ready = set(subs_ready)
            for sub in self._subs:
                if sub.handle.pointer in ready:
                    self._take_subscription(sub)
        if timers_ready:
            ready = set(timers_ready)
            for tmr in self._timers:
                if tmr.handle.pointer in ready and tmr.handle.is_timer_ready():
                    tmr.handle.call_timer()
                    _finish(tmr.callback())
                    self._local.drain()  # a tick's sample answered before the next timer's work
        if services_ready:
            ready = set(services_ready)
            for srv in self._services:
                if srv.handle.pointer in ready:
                    taken, depth = 0, _queue_depth(srv)
                    for _ in range(depth):  # every request queued since the last look
                        request, header = srv.handle.service_take_request(srv.srv_type.Request)
                        if header is None:
                            break
                        taken += 1
                        response = _finish(srv.callback(request, srv.srv_type.Response()))
                        srv.send_response(response, header)
                    _note_full_queue(srv, taken, depth)
        if clients_ready:
            ready = set(clients_ready)
            for cli in self._clients:
                if cli.handle.pointer in ready:
                    header, response = cli.handle.take_response(cli.srv_type.Response)
                    if header is not None:
                        try:
                            future = cli.get_pending_request(header.request_id.sequence_number)
                        except KeyError:
                            continue
                        future.set_result(response)
        if guards_ready:
            ready = set(guards_ready)
            for gc in self._guards:
                if gc.handle.pointer in ready and gc.callback is not None:
                    _finish(gc.callback())
        for waitable in ready_waitables:
            _finish(waitable.execute(waitable.take_data()))
        self._local.drain()

    @staticmethod
    def _take_subscription(sub: Subscription, limit: int = DRAIN_LIMIT) -> None:
        sourced = getattr(sub, "sourced_take", None)  # hydro_ros.source.attach: (bytes, publisher GID)
        if sourced is not None:
            for _ in range(limit):
                taken = sourced()
                if taken is None:
                    return
                _finish(sub.callback(*taken))
            return
        for _ in range(limit):
            msg_info = sub.handle.take_message(sub.msg_type, sub.raw)
            if msg_info is None:
                return
            # private: rclpy keeps the result of its own check of the callback's signature only here;
            # checking the signature again would be a second rule that could disagree with rclpy's
            if sub._callback_type is Subscription.CallbackType.MessageOnly:
                _finish(sub.callback(msg_info[0]))
            else:
                _finish(sub.callback(*msg_info))

    def spin(self) -> None:
        """Spin until the context shuts down (SIGINT) or :meth:`shutdown`."""
        while not self._is_shutdown and self._context.ok():
            self.spin_once(0.5)

    def spin_until(self, done: Callable[[], bool], timeout_sec: float | None = None, poll: float = 0.1) -> bool:
        """Spin until ``done()`` is true; False if ``timeout_sec`` passed first."""
        deadline = None if timeout_sec is None else time.monotonic() + timeout_sec
        while not done():
            if self._is_shutdown:
                return False
            left = poll if deadline is None else min(poll, deadline - time.monotonic())
            if left <= 0:
                return False
            self.spin_once(left)
        return True

    def shutdown(self) -> None:
        """Release the handles; the nodes stay usable (destroy them after this)."""
        self._is_shutdown = True
        for node in list(self._nodes):
            self.remove_node(node)
        self._wait_set = None  # destroyed while its handles and the context are still held
        self._stack.close()
        self._signature = None
        with suppress(InvalidHandle, ValueError):
            self._sigint.destroy()
        self._guard.destroy()
