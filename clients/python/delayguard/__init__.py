"""delayguard: Python client of the delayguard safety guard's IPC contract.

- payload types (``VehicleState``, ``PolicyQuery``, ``PolicyAction``, ``GuardTelemetry``, ...)
  as ``ctypes`` structures with their iceoryx2 type names, built from ``ipc_layout.json``;
- :class:`Domain`: a run's namespace and its iceoryx2 configuration (``global.prefix``,
  ``global.root-path``), service names, clean-up;
- :func:`serve`: serve a policy function to the guard (event wake-up or busy-poll);
- :class:`ControlClient`: the guard's control plane (status, activate, backup, parameters);
- :class:`TelemetrySubscriber`: the guard's per-cycle telemetry.
"""

from .codec import CodecError, decode, encode
from .control import ControlClient, NoGuard, Refused, TelemetrySubscriber
from .domain import Domain, DomainError, tag
from .policy import PolicyServer, serve
from .schema import (
    CONSTANTS,
    GUARD_MODES,
    MANIFEST,
    PAYLOADS,
    ActuatorCommand,
    GuardTelemetry,
    PolicyAction,
    PolicyQuery,
    VehicleState,
    name_from_bytes,
    to_dict,
)

__all__ = [
    "CONSTANTS", "GUARD_MODES", "MANIFEST", "PAYLOADS", "ActuatorCommand", "CodecError",
    "ControlClient", "Domain", "DomainError", "GuardTelemetry", "NoGuard", "PolicyAction",
    "PolicyQuery", "PolicyServer", "Refused", "TelemetrySubscriber", "VehicleState", "decode",
    "encode", "name_from_bytes", "serve", "tag", "to_dict",
]
