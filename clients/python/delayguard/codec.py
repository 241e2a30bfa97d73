"""The control plane's bincode codec, driven by the type registry in ``ipc_layout.json``.

The Rust side encodes ``ControlRequest`` / ``ControlReply`` with bincode 2's standard
configuration. The registry (traced from the Rust types by ``serde-reflection``) says, for each
type, its fields in order or its variants with their indices; this module walks it, so a field
or variant added in Rust reaches Python by regenerating the manifest, not by editing code.

Values in Python:

- a struct is a ``dict`` of its fields;
- an enum value is ``"Variant"`` (unit variant) or ``{"Variant": payload}``, the payload being
  the newtype's value or a ``dict`` of a struct variant's fields;
- ``Option`` is ``None`` or the value; strings are ``str``; numbers ``int`` / ``float``.

Wire format (bincode 2, standard): unsigned integers are varints (below 251 one byte, else a
marker 251/252/253 followed by a little-endian u16/u32/u64), signed integers are zig-zag
encoded varints, ``f64`` is 8 bytes little-endian, ``bool`` one byte, an enum starts with its
variant index as a varint, a string or sequence with its length as a varint, an ``Option``
with one byte 0 (None) or 1 (Some).
"""

import struct
from typing import Any, Dict, List, Tuple

from .schema import MANIFEST

REGISTRY: Dict[str, Any] = MANIFEST["control"]["registry"]
MAX_MESSAGE_BYTES: int = MANIFEST["control"]["max_message_bytes"]


class CodecError(ValueError):
    """A value does not fit the schema, or bytes do not decode to one message."""


def _uvarint(n: int) -> bytes:
    if n < 0:
        raise CodecError(f"negative value {n} for an unsigned integer")
    if n < 251:
        return bytes([n])
    if n <= 0xFFFF:
        return b"\xfb" + struct.pack("<H", n)
    if n <= 0xFFFF_FFFF:
        return b"\xfc" + struct.pack("<I", n)
    if n <= 0xFFFF_FFFF_FFFF_FFFF:
        return b"\xfd" + struct.pack("<Q", n)
    raise CodecError(f"{n} does not fit in 64 bits")


_UNSIGNED_MAX = {"U8": 0xFF, "U16": 0xFFFF, "U32": 0xFFFF_FFFF, "U64": 0xFFFF_FFFF_FFFF_FFFF}
_SIGNED_BITS = {"I8": 8, "I16": 16, "I32": 32, "I64": 64}


def _encode(fmt: Any, value: Any, out: bytearray, where: str) -> None:
    if isinstance(fmt, str):
        if fmt == "UNIT":
            return
        if fmt == "BOOL":
            if not isinstance(value, bool):
                raise CodecError(f"{where}: expected a bool, got {value!r}")
            out.append(1 if value else 0)
        elif fmt in _UNSIGNED_MAX:
            if isinstance(value, bool) or not isinstance(value, int):
                raise CodecError(f"{where}: expected an integer, got {value!r}")
            if not 0 <= value <= _UNSIGNED_MAX[fmt]:
                raise CodecError(f"{where}: {value} out of range for {fmt.lower()}")
            out += _uvarint(value)
        elif fmt in _SIGNED_BITS:
            if isinstance(value, bool) or not isinstance(value, int):
                raise CodecError(f"{where}: expected an integer, got {value!r}")
            bits = _SIGNED_BITS[fmt]
            if not -(1 << (bits - 1)) <= value < (1 << (bits - 1)):
                raise CodecError(f"{where}: {value} out of range for {fmt.lower()}")
            out += _uvarint((value << 1) ^ (value >> (bits - 1)))
        elif fmt == "F64":
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise CodecError(f"{where}: expected a number, got {value!r}")
            out += struct.pack("<d", float(value))
        elif fmt == "F32":
            out += struct.pack("<f", float(value))
        elif fmt == "STR":
            if not isinstance(value, str):
                raise CodecError(f"{where}: expected a string, got {value!r}")
            raw = value.encode("utf-8")
            out += _uvarint(len(raw)) + raw
        else:
            raise CodecError(f"{where}: format {fmt} is not supported")
        return
    (kind, inner), = fmt.items()
    if kind == "OPTION":
        if value is None:
            out.append(0)
        else:
            out.append(1)
            _encode(inner, value, out, where)
    elif kind == "TYPENAME":
        _encode_container(inner, value, out, where)
    elif kind == "SEQ":
        out += _uvarint(len(value))
        for i, v in enumerate(value):
            _encode(inner, v, out, f"{where}[{i}]")
    elif kind == "TUPLE":
        for i, (f, v) in enumerate(zip(inner, value, strict=True)):
            _encode(f, v, out, f"{where}.{i}")
    else:
        raise CodecError(f"{where}: format {kind} is not supported")


def _encode_fields(fields: List[Dict[str, Any]], value: Any, out: bytearray, where: str) -> None:
    if not isinstance(value, dict):
        raise CodecError(f"{where}: expected a dict of fields, got {value!r}")
    names = [next(iter(f)) for f in fields]
    extra = set(value) - set(names)
    if extra:
        raise CodecError(f"{where}: unknown fields {sorted(extra)}; fields are {names}")
    for f in fields:
        (name, ffmt), = f.items()
        if name not in value:
            raise CodecError(f"{where}: field {name!r} missing")
        _encode(ffmt, value[name], out, f"{where}.{name}")


def _encode_container(type_name: str, value: Any, out: bytearray, where: str) -> None:
    container = REGISTRY[type_name]
    if container == "UNITSTRUCT":
        return
    (kind, inner), = container.items()
    if kind == "STRUCT":
        _encode_fields(inner, value, out, where or type_name)
    elif kind == "NEWTYPESTRUCT":
        _encode(inner, value, out, where or type_name)
    elif kind == "ENUM":
        if isinstance(value, str):
            variant, payload = value, None
        elif isinstance(value, dict) and len(value) == 1:
            (variant, payload), = value.items()
        else:
            raise CodecError(f"{where or type_name}: expected 'Variant' or {{'Variant': ...}}")
        for index, v in inner.items():
            (name, vfmt), = v.items()
            if name != variant:
                continue
            out += _uvarint(int(index))
            w = f"{where or type_name}::{name}"
            if vfmt == "UNIT":
                if payload is not None:
                    raise CodecError(f"{w} takes no value")
            elif "NEWTYPE" in vfmt:
                _encode(vfmt["NEWTYPE"], payload, out, w)
            elif "STRUCT" in vfmt:
                _encode_fields(vfmt["STRUCT"], payload, out, w)
            elif "TUPLE" in vfmt:
                _encode({"TUPLE": vfmt["TUPLE"]}, payload, out, w)
            return
        names = [next(iter(v)) for v in inner.values()]
        raise CodecError(f"{type_name}: no variant {variant!r}; variants are {names}")
    else:
        raise CodecError(f"{type_name}: container {kind} is not supported")


def encode(type_name: str, value: Any) -> bytes:
    """Encodes ``value`` as the registry type ``type_name`` (e.g. ``"ControlRequest"``)."""
    out = bytearray()
    _encode_container(type_name, value, out, "")
    if len(out) > MAX_MESSAGE_BYTES:
        raise CodecError(f"message of {len(out)} bytes exceeds {MAX_MESSAGE_BYTES}")
    return bytes(out)


class _Reader:
    def __init__(self, data: bytes) -> None:
        self.data = data
        self.pos = 0

    def take(self, n: int) -> bytes:
        if self.pos + n > len(self.data):
            raise CodecError(f"message ends at byte {len(self.data)}, {n} more needed")
        b = self.data[self.pos : self.pos + n]
        self.pos += n
        return b

    def uvarint(self) -> int:
        first = self.take(1)[0]
        if first < 251:
            return first
        size = {251: 2, 252: 4, 253: 8}.get(first)
        if size is None:
            raise CodecError(f"varint marker {first} not supported")
        return int.from_bytes(self.take(size), "little")


def _decode(fmt: Any, r: _Reader) -> Any:
    if isinstance(fmt, str):
        if fmt == "UNIT":
            return None
        if fmt == "BOOL":
            b = r.take(1)[0]
            if b > 1:
                raise CodecError(f"invalid bool byte {b}")
            return b == 1
        if fmt in _UNSIGNED_MAX:
            v = r.uvarint()
            if v > _UNSIGNED_MAX[fmt]:
                raise CodecError(f"{v} out of range for {fmt.lower()}")
            return v
        if fmt in _SIGNED_BITS:
            z = r.uvarint()
            return (z >> 1) ^ -(z & 1)
        if fmt == "F64":
            return struct.unpack("<d", r.take(8))[0]
        if fmt == "F32":
            return struct.unpack("<f", r.take(4))[0]
        if fmt == "STR":
            n = r.uvarint()
            if n > MAX_MESSAGE_BYTES:
                raise CodecError(f"string length {n} exceeds the message limit")
            return r.take(n).decode("utf-8")
        raise CodecError(f"format {fmt} is not supported")
    (kind, inner), = fmt.items()
    if kind == "OPTION":
        tag = r.take(1)[0]
        if tag > 1:
            raise CodecError(f"invalid Option tag {tag}")
        return _decode(inner, r) if tag == 1 else None
    if kind == "TYPENAME":
        return _decode_container(inner, r)
    if kind == "SEQ":
        n = r.uvarint()
        if n > MAX_MESSAGE_BYTES:
            raise CodecError(f"sequence length {n} exceeds the message limit")
        return [_decode(inner, r) for _ in range(n)]
    if kind == "TUPLE":
        return tuple(_decode(f, r) for f in inner)
    raise CodecError(f"format {kind} is not supported")


def _decode_fields(fields: List[Dict[str, Any]], r: _Reader) -> Dict[str, Any]:
    out = {}
    for f in fields:
        (name, ffmt), = f.items()
        out[name] = _decode(ffmt, r)
    return out


def _decode_container(type_name: str, r: _Reader) -> Any:
    container = REGISTRY[type_name]
    if container == "UNITSTRUCT":
        return None
    (kind, inner), = container.items()
    if kind == "STRUCT":
        return _decode_fields(inner, r)
    if kind == "NEWTYPESTRUCT":
        return _decode(inner, r)
    if kind == "ENUM":
        index = r.uvarint()
        v = inner.get(str(index))
        if v is None:
            raise CodecError(f"{type_name}: no variant with index {index}")
        (name, vfmt), = v.items()
        if vfmt == "UNIT":
            return name
        if "NEWTYPE" in vfmt:
            return {name: _decode(vfmt["NEWTYPE"], r)}
        if "STRUCT" in vfmt:
            return {name: _decode_fields(vfmt["STRUCT"], r)}
        if "TUPLE" in vfmt:
            return {name: _decode({"TUPLE": vfmt["TUPLE"]}, r)}
    raise CodecError(f"{type_name}: container {kind} is not supported")


def decode(type_name: str, data: bytes) -> Any:
    """Decodes exactly one ``type_name`` from ``data`` (trailing bytes are an error)."""
    if len(data) > MAX_MESSAGE_BYTES:
        raise CodecError(f"message of {len(data)} bytes exceeds {MAX_MESSAGE_BYTES}")
    r = _Reader(bytes(data))
    value = _decode_container(type_name, r)
    if r.pos != len(r.data):
        raise CodecError(f"{len(r.data) - r.pos} trailing bytes after a complete message")
    return value


def _variants(type_name: str) -> List[Tuple[int, str]]:
    return [(int(i), next(iter(v))) for i, v in REGISTRY[type_name]["ENUM"].items()]
