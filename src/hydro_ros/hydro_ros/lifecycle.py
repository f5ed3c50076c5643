"""Drive a managed (lifecycle) node through its standard services, from any rclpy node.

:class:`LifecycleClient` wraps ``/<node>/change_state`` and ``/<node>/get_state`` (the services of
``rclpy.lifecycle`` / ``rclcpp_lifecycle``). The caller supplies ``spin(timeout_s)``, which spins
the executor the client node is on, so the same code serves nodes in other processes and nodes on
the caller's own executor (the in-process stack).
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from typing import Any

from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.node import Node

from hydro_common.errors import StackError

#: The transitions by their standard labels (``shutdown`` is resolved by the node from its state).
TRANSITIONS = ("configure", "activate", "deactivate", "cleanup", "shutdown")
#: The state each transition ends in when it succeeds.
GOAL = {"configure": "inactive", "activate": "active", "deactivate": "inactive", "cleanup": "unconfigured",
        "shutdown": "finalized"}
#: Seconds one request waits for its response before the client looks at the state and asks again.
ATTEMPT_TIMEOUT = 2.0


class LifecycleClient:
    """The lifecycle services of the managed node ``target`` (a node name, with or without ``/``)."""

    def __init__(self, node: Node, target: str) -> None:
        self.target = target.lstrip("/")
        self._change = node.create_client(ChangeState, f"/{self.target}/change_state")
        self._get = node.create_client(GetState, f"/{self.target}/get_state")

    def ready(self) -> bool:
        """True once both services are available."""
        return self._change.service_is_ready() and self._get.service_is_ready()

    def _call(self, client: Any, request: Any, spin: Callable[[float], None], timeout: float) -> Any:
        """One request; its response, or None after ``timeout`` seconds."""
        future = client.call_async(request)
        deadline = time.monotonic() + timeout
        while not future.done():
            if time.monotonic() > deadline:
                client.remove_pending_request(future)
                return None
            spin(0.02)
        return future.result()

    def change_state(self, transition: str, spin: Callable[[float], None], timeout: float = 10.0) -> None:
        """Request ``transition`` (one of :data:`TRANSITIONS`); :class:`StackError` if it is refused.

        A response can be lost while the service's reply path is still matching (DDS matches the
        request and the reply topics separately, and ``service_is_ready`` sees the first only), so
        an unanswered request is followed by ``get_state``: the transition counts as done when the
        node is in its goal state, and is sent again when the node is still where it was.
        """
        if transition not in TRANSITIONS:
            raise StackError(f"unknown lifecycle transition {transition!r}; expected one of {', '.join(TRANSITIONS)}")
        deadline = time.monotonic() + timeout
        request = ChangeState.Request(transition=Transition(label=transition))
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise StackError(f"{self.target}: no answer to the {transition} transition within {timeout:g} s")
            response = self._call(self._change, request, spin, min(ATTEMPT_TIMEOUT, left))
            if response is not None:
                if response.success:
                    return
                state = self.get_state(spin, max(1.0, deadline - time.monotonic()))
                if state == GOAL[transition]:  # an earlier, unanswered request did it
                    return
                raise StackError(f"{self.target}: the {transition} transition was refused (now {state}; "
                                 "the node's log says why)")
            with contextlib.suppress(StackError):
                if self.get_state(spin, max(0.1, min(ATTEMPT_TIMEOUT, deadline - time.monotonic()))) \
                        == GOAL[transition]:
                    return

    def get_state(self, spin: Callable[[float], None], timeout: float = 10.0) -> str:
        """The label of the node's current state (``unconfigured``, ``inactive``, ``active``, ...)."""
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            response = self._call(self._get, GetState.Request(), spin, min(ATTEMPT_TIMEOUT, left))
            if response is not None:
                return str(response.current_state.label)
        raise StackError(f"{self.target}: no answer to get_state within {timeout:g} s")

    def destroy(self, node: Node) -> None:
        """Destroy the two service clients of ``node``."""
        node.destroy_client(self._change)
        node.destroy_client(self._get)
