"""The IPC contract, built at import time from ``ipc_layout.json``.

``ipc_layout.json`` is the output of ``guard ipc-layout --json`` (the Rust crate ``ipc_schema``
describing itself). Nothing here repeats a size, an offset or a variant index by hand: the
``ctypes`` structures below are generated from the manifest's field lists and checked against
its sizes, alignments and offsets, and :mod:`delayguard.codec` encodes the control plane from
the manifest's type registry. The test ``python_client_manifest_matches_the_rust_types``
(``tests/tests/python_e2e.rs``) fails when the committed file and the Rust types differ, and
prints the command that regenerates it::

    cargo run -q -p guard -- ipc-layout --json > clients/python/delayguard/ipc_layout.json
"""

import ctypes
import json
import re
from importlib import resources
from typing import Any, Dict

MANIFEST: Dict[str, Any] = json.loads(
    resources.files("delayguard").joinpath("ipc_layout.json").read_text(encoding="utf-8")
)

_SCALARS = {
    "u8": ctypes.c_uint8,
    "u32": ctypes.c_uint32,
    "u64": ctypes.c_uint64,
    "f64": ctypes.c_double,
}
_ARRAY = re.compile(r"^\[(\w+); (\d+)\]$")

PAYLOADS: Dict[str, type] = {}


def _ctype(ty: str) -> Any:
    if ty in _SCALARS:
        return _SCALARS[ty]
    m = _ARRAY.match(ty)
    if m:
        return _ctype(m.group(1)) * int(m.group(2))
    if ty in PAYLOADS:
        return PAYLOADS[ty]
    raise TypeError(f"ipc_layout.json: unknown field type {ty!r}")


def _structure(layout: Dict[str, Any]) -> type:
    fields = [(f["name"], _ctype(f["ty"])) for f in layout["fields"]]
    type_name = layout["type_name"]

    def _type_name(cls: type) -> str:
        # iceoryx2's Python binding registers a class under its Python name unless it has a
        # `type_name()`; the Rust side registered the name from `#[type_name(..)]`, and a
        # mismatch makes opening the service fail with IncompatibleRequestOrResponseType.
        return type_name

    def _repr(self: Any) -> str:
        inner = ", ".join(
            f"{n}={getattr(self, n)!r}" for n, _ in fields if not n.startswith("_")
        )
        return f"{layout['name']}({inner})"

    cls = type(
        layout["name"],
        (ctypes.Structure,),
        {
            "_fields_": fields,
            "type_name": classmethod(_type_name),
            "__repr__": _repr,
            "__doc__": f"``{type_name}``: {layout['size']} bytes, align {layout['align']}.",
        },
    )
    if ctypes.sizeof(cls) != layout["size"] or ctypes.alignment(cls) != layout["align"]:
        raise TypeError(
            f"{layout['name']}: ctypes gives {ctypes.sizeof(cls)} bytes / align "
            f"{ctypes.alignment(cls)}, the manifest {layout['size']} / {layout['align']}"
        )
    for f in layout["fields"]:
        if getattr(cls, f["name"]).offset != f["offset"]:
            raise TypeError(f"{layout['name']}.{f['name']}: offset differs from the manifest")
    return cls


for _layout in MANIFEST["payloads"]:
    PAYLOADS[_layout["name"]] = _structure(_layout)

VehicleState = PAYLOADS["VehicleState"]
ActuatorCommand = PAYLOADS["ActuatorCommand"]
PolicyQuery = PAYLOADS["PolicyQuery"]
PolicyAction = PAYLOADS["PolicyAction"]
GuardTelemetry = PAYLOADS["GuardTelemetry"]

#: Named bits and numbers, e.g. ``CONSTANTS["GuardTelemetry.FAULT_POLICY"]``.
CONSTANTS: Dict[str, int] = {c["name"]: c["value"] for c in MANIFEST["constants"]}

#: Service settings by name below ``delayguard/<domain>/``.
SERVICES: Dict[str, Dict[str, Any]] = {
    s["name"]: {**s, "settings": dict(s["settings"])} for s in MANIFEST["services"]
}

#: ``GuardTelemetry.mode`` / ``GuardStatus.mode`` names by index (from the control registry).
GUARD_MODES: Dict[int, str] = {
    int(i): next(iter(v)) for i, v in MANIFEST["control"]["registry"]["GuardMode"]["ENUM"].items()
}

#: ``PolicyAction.status`` values.
STATUS_OK = 0
STATUS_CANNOT_ACT = 1
STATUS_ERROR = 2


def name_from_bytes(raw: Any) -> str:
    """A NUL-padded UTF-8 name (``GuardTelemetry.active_policy``)."""
    data = bytes(raw)
    return data.split(b"\0", 1)[0].decode("utf-8", errors="replace")


def to_dict(value: Any) -> Dict[str, Any]:
    """A payload as a dict of its fields (names decoded, arrays as lists, padding left out)."""
    out: Dict[str, Any] = {}
    for name, ty in value._fields_:
        if name.startswith("_"):
            continue
        v = getattr(value, name)
        if isinstance(v, ctypes.Structure):
            v = to_dict(v)
        elif isinstance(v, ctypes.Array):
            v = name_from_bytes(v) if ty._type_ is ctypes.c_uint8 else list(v)
        out[name] = v
    return out
