"""iceoryx2 ports for delayguard services, with the same settings as the Rust processes.

Whoever starts first creates a service; the settings below (from ``ipc_layout.json``) are the
ones the Rust side asks for, so opening works in either order. Senders notify the wake-up event
of the same name after every sample or request; servers notify ``<service>/response`` after
every answer (see ``ipc_schema/README.md``).
"""

import time
from typing import Any, Callable, Optional

import iceoryx2 as iox2

from .schema import SERVICES


def _name(s: str) -> "iox2.ServiceName":
    return iox2.ServiceName.new(s)


def _apply(builder: Any, service: str) -> Any:
    for key, value in SERVICES[service]["settings"].items():
        if key == "initial_max_slice_len":
            continue  # a port setting, not a service one
        builder = getattr(builder, key)(value)
    return builder


def request_response(node: "iox2.Node", full_name: str, spec: str, req: Any, res: Any) -> Any:
    builder = node.service_builder(_name(full_name)).request_response(req, res)
    return _apply(builder, spec).open_or_create()


def publish_subscribe(node: "iox2.Node", full_name: str, spec: str, payload: Any) -> Any:
    builder = node.service_builder(_name(full_name)).publish_subscribe(payload)
    return _apply(builder, spec).open_or_create()


def notifier(node: "iox2.Node", full_name: str) -> "iox2.Notifier":
    return node.service_builder(_name(full_name)).event().open_or_create().notifier_builder().create()


def listener(node: "iox2.Node", full_name: str) -> "iox2.Listener":
    return node.service_builder(_name(full_name)).event().open_or_create().listener_builder().create()


class Waiter:
    """Waits for ``ready()`` by spinning (``"busy"``) or sleeping on a wake-up event (``"event"``)."""

    def __init__(self, wake: str, listen: Optional["iox2.Listener"]) -> None:
        if wake not in ("busy", "event"):
            raise ValueError(f"unknown wake strategy {wake!r}: use 'busy' or 'event'")
        self.wake = wake
        self.listener = listen

    def wait_until(self, timeout_s: float, ready: Callable[[], bool]) -> bool:
        deadline = time.monotonic() + timeout_s
        while True:
            if ready():
                return True
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            if self.wake == "event" and self.listener is not None:
                # Consumes the notifications that arrived; the data is read by `ready`.
                try:
                    self.listener.timed_wait(iox2.Duration.from_secs_f64(min(left, 0.1)))
                except iox2.ListenerWaitError:
                    # A signal interrupted the wait: the caller checks its stop flag.
                    return ready()
