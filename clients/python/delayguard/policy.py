"""Serving a policy to the guard: :func:`serve`.

The guard sends a ``PolicyQuery`` on ``delayguard/<domain>/policy/<name>`` and expects a
``PolicyAction`` with the same ``query_id``. A policy must be a pure function of the query's
state (the guard rolls it out over predicted states).
"""

import gc
import math
import signal
import threading
import time
from typing import Any, Callable, Optional, Tuple, Union

from . import ports
from .domain import Domain
from .schema import STATUS_CANNOT_ACT, STATUS_ERROR, STATUS_OK, PolicyAction, PolicyQuery

#: What a policy function returns: ``(steering_rad, accel_mps2)``, or ``None`` when it cannot
#: act on the state (the guard then treats the policy as failed for that query).
Answer = Optional[Tuple[float, float]]


class PolicyServer:
    """One policy's server port, with its wake-up listener and response notifier."""

    def __init__(self, name: str, domain: Union[str, Domain], wake: str = "event") -> None:
        self.domain = domain if isinstance(domain, Domain) else Domain(domain)
        self.name = name
        self.service_name = self.domain.policy_service(name)
        self.node = self.domain.node(f"py-policy-{name}")
        service = ports.request_response(
            self.node, self.service_name, "policy/<name>", PolicyQuery, PolicyAction
        )
        # max_servers is 1: a second server of the same name fails here.
        self.server = service.server_builder().create()
        self.response_notifier = ports.notifier(self.node, self.service_name + "/response")
        listen = ports.listener(self.node, self.service_name) if wake == "event" else None
        self.waiter = ports.Waiter(wake, listen)
        self.answered = 0

    def serve_pending(self, policy_fn: Callable[[Any], Answer]) -> int:
        """Answers every waiting query; returns how many."""
        n = 0
        while True:
            active = self.server.receive()
            if active is None:
                return n
            query = active.payload().contents
            action = PolicyAction(query_id=query.query_id)
            try:
                answer = policy_fn(query.state)
            except Exception:  # noqa: BLE001 - a policy bug is reported to the guard, not fatal
                action.status = STATUS_ERROR
            else:
                if answer is None:
                    action.status = STATUS_CANNOT_ACT
                else:
                    steer, accel = float(answer[0]), float(answer[1])
                    if math.isfinite(steer) and math.isfinite(accel):
                        action.steering_rad, action.accel_mps2 = steer, accel
                        action.status = STATUS_OK
                    else:
                        action.status = STATUS_ERROR
            active.send_copy(action)
            self.response_notifier.notify()
            n += 1
            self.answered += 1

    def close(self) -> None:
        """Drops the ports and the node (the guard then sees the server gone)."""
        for port in (self.server, self.response_notifier, self.waiter.listener):
            if port is not None:
                port.delete()
        self.waiter.listener = None
        del self.node

    def wait(self, timeout_s: float) -> bool:
        return self.waiter.wait_until(timeout_s, lambda: self.server.has_requests)


def serve(
    policy_fn: Callable[[Any], Answer],
    name: str,
    domain: Union[str, Domain],
    wake: str = "event",
    stop: Optional[threading.Event] = None,
    on_ready: Optional[Callable[[PolicyServer], None]] = None,
    duration_s: float = 0.0,
) -> int:
    """Serves ``policy_fn`` as the policy ``name`` in ``domain`` until stopped.

    ``policy_fn(state)`` gets a ``VehicleState`` and returns ``(steering_rad, accel_mps2)`` or
    ``None`` (cannot act); an exception or a non-finite value is answered with the error status.
    ``wake="event"`` sleeps on the wake-up event between queries (no CPU while idle);
    ``wake="busy"`` spins (lowest latency, one core busy). The loop ends on ``stop``, on
    SIGINT/SIGTERM (when called from the main thread), or after ``duration_s`` (0: never).
    Returns the number of queries answered.
    """
    stop = stop or threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
    server = PolicyServer(name, domain, wake)
    if on_ready is not None:
        on_ready(server)
    end = time.monotonic() + duration_s if duration_s > 0 else math.inf
    try:
        while not stop.is_set() and time.monotonic() < end:
            if server.wait(0.1):
                server.serve_pending(policy_fn)
    finally:
        answered = server.answered
        server.close()
        del server
        gc.collect()
        # The last process of a domain removes its files (as the Rust processes do).
        Domain(domain.name if isinstance(domain, Domain) else domain).remove_if_unused()
    return answered
