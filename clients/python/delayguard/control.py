"""A client of the guard's control plane (``guard/control``) and its telemetry.

Requests and replies are the bincode ``ControlRequest`` / ``ControlReply`` of
``ipc_schema::control``, encoded by :mod:`delayguard.codec` from the manifest. ``guard ctl`` is
the same client in Rust.
"""

import ctypes
from typing import Any, Dict, Iterator, Optional, Union

import iceoryx2 as iox2

from . import codec, ports
from .domain import Domain
from .schema import GuardTelemetry, to_dict

_BYTES = iox2.Slice[ctypes.c_uint8]


class Refused(RuntimeError):
    """The guard refused the request; nothing changed. ``reason`` says why."""

    def __init__(self, reason: str) -> None:
        super().__init__(f"refused: {reason}")
        self.reason = reason


class NoGuard(RuntimeError):
    """No guard serves the domain's control plane, or it did not answer in time."""


class ControlClient:
    """Sends control requests to the guard of ``domain``."""

    def __init__(self, domain: Union[str, Domain], wake: str = "event") -> None:
        self.domain = domain if isinstance(domain, Domain) else Domain(domain)
        self.node = self.domain.node("py-control")
        self.service_name = self.domain.service("guard/control")
        service = ports.request_response(
            self.node, self.service_name, "guard/control", _BYTES, _BYTES
        )
        self.client = (
            service.client_builder()
            .initial_max_slice_len(codec.MAX_MESSAGE_BYTES)
            .allocation_strategy(iox2.AllocationStrategy.Static)
            .create()
        )
        self.request_notifier = ports.notifier(self.node, self.service_name)
        listen = ports.listener(self.node, self.service_name + "/response") if wake == "event" else None
        self.waiter = ports.Waiter(wake, listen)

    def request(self, request: Any, timeout_s: float = 5.0) -> Any:
        """Sends one ``ControlRequest`` value and returns the decoded ``ControlReply``."""
        data = codec.encode("ControlRequest", request)
        loan = self.client.loan_slice_uninit(len(data))
        ctypes.memmove(loan.payload().as_ptr(), data, len(data))
        pending = loan.assume_init().send()
        if pending.number_of_server_connections == 0:
            raise NoGuard(f"no guard serves {self.service_name}")
        self.request_notifier.notify()
        reply: Dict[str, Any] = {}

        def ready() -> bool:
            response = pending.receive()
            if response is not None:
                view = response.payload().as_memory_view()
                reply["value"] = codec.decode("ControlReply", bytes(view))
                return True
            return not pending.is_connected

        if not self.waiter.wait_until(timeout_s, ready) or "value" not in reply:
            raise NoGuard(f"no reply from {self.service_name} within {timeout_s} s")
        return reply["value"]

    def _expect_done(self, request: Any, timeout_s: float) -> None:
        reply = self.request(request, timeout_s)
        if reply == "Done":
            return
        if isinstance(reply, dict) and "Refused" in reply:
            raise Refused(reply["Refused"]["reason"])
        raise codec.CodecError(f"unexpected reply {reply!r}")

    def status(self, timeout_s: float = 5.0) -> Dict[str, Any]:
        """``GuardStatus`` as a dict (``mode`` is the variant name, e.g. ``"Primary"``)."""
        reply = self.request("GetStatus", timeout_s)
        if isinstance(reply, dict) and "Status" in reply:
            return reply["Status"]
        raise codec.CodecError(f"unexpected reply to GetStatus: {reply!r}")

    def activate(self, name: str, timeout_s: float = 5.0) -> None:
        """Health-checks the policy ``name`` and makes it the primary; :class:`Refused` if not."""
        self._expect_done({"ActivatePolicy": {"name": name}}, timeout_s)

    def set_backup(self, name: Optional[str], timeout_s: float = 5.0) -> None:
        """The backup policy, or ``None`` for the minimum-risk manoeuvre."""
        self._expect_done({"SetBackupPolicy": {"name": name}}, timeout_s)

    def set_parameter(self, key: str, value: Union[bool, int, float, str], timeout_s: float = 5.0) -> None:
        """``q_ac``, ``r_ac`` (numbers) or ``delay`` (an estimator spec)."""
        if isinstance(value, bool):
            v: Any = {"Bool": value}
        elif isinstance(value, int):
            v = {"Int": value}
        elif isinstance(value, float):
            v = {"Float": value}
        else:
            v = {"Text": str(value)}
        self._expect_done({"SetParameter": {"key": key, "value": v}}, timeout_s)


class TelemetrySubscriber:
    """Receives the guard's ``GuardTelemetry``, one record per cycle."""

    def __init__(self, domain: Union[str, Domain], wake: str = "event") -> None:
        self.domain = domain if isinstance(domain, Domain) else Domain(domain)
        self.node = self.domain.node("py-telemetry")
        name = self.domain.service("guard/telemetry")
        service = ports.publish_subscribe(self.node, name, "guard/telemetry", GuardTelemetry)
        self.subscriber = service.subscriber_builder().create()
        listen = ports.listener(self.node, name) if wake == "event" else None
        self.waiter = ports.Waiter(wake, listen)

    def try_receive(self) -> Optional[Any]:
        """The next record (a ``GuardTelemetry`` copy), or ``None``."""
        sample = self.subscriber.receive()
        if sample is None:
            return None
        record = GuardTelemetry()
        ctypes.memmove(ctypes.addressof(record), sample.payload_ptr, ctypes.sizeof(record))
        return record

    def wait(self, timeout_s: float) -> Optional[Any]:
        got: Dict[str, Any] = {}

        def ready() -> bool:
            got["r"] = self.try_receive()
            return got["r"] is not None

        self.waiter.wait_until(timeout_s, ready)
        return got.get("r")

    def records(self, timeout_s: float = 5.0) -> Iterator[Dict[str, Any]]:
        """Records as dicts until none arrives for ``timeout_s``."""
        while True:
            r = self.wait(timeout_s)
            if r is None:
                return
            yield to_dict(r)
