"""The base of the contract's messages: validation on construction, dict and msgpack round trips.

Every message in common/messages.py is a frozen dataclass deriving from `Message`, its fields
declared with `spec(check)`: construction runs each field's validator (common/fields.py) and
the class's own cross-field `validate`.
"""

from __future__ import annotations

import time
from dataclasses import MISSING, field, fields
from typing import Any

import msgpack

from common.errors import MessageError


def unpack(payload: bytes) -> Any:
    """msgpack bytes -> Python object; anything else is a bad_request on the payload."""
    try:
        return msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types
        raise MessageError("payload", f"not valid msgpack ({type(exc).__name__})") from None


def pack(obj: Any) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def now_ns() -> int:
    return time.time_ns()


def spec(check, default=MISSING, keep_none=False):
    if default is MISSING:
        return field(metadata={"check": check, "keep_none": keep_none})
    return field(default=default, metadata={"check": check, "keep_none": keep_none})


def _plain(value: Any) -> Any:
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    if isinstance(value, Message):
        return value.to_dict()
    return value


class Message:
    """Base of every message: validation on construction, dict and msgpack round trips."""

    def __post_init__(self) -> None:
        for f in fields(self):
            check = f.metadata.get("check")
            if check is not None:
                object.__setattr__(self, f.name, check(f.name, getattr(self, f.name)))
        self.validate()

    def validate(self) -> None:
        """Rules across fields; subclasses raise MessageError naming the field."""

    @classmethod
    def from_dict(cls, data: Any, prefix: str = ""):
        if not isinstance(data, dict):
            raise MessageError(
                prefix.rstrip(".") or "payload", f"expected a map, got {type(data).__name__}"
            )
        kwargs = {}
        for f in fields(cls):
            if f.name in data:
                kwargs[f.name] = data[f.name]
            elif f.default is MISSING and f.default_factory is MISSING:
                raise MessageError(prefix + f.name, "missing (required)")
        try:
            return cls(**kwargs)
        except MessageError as exc:
            if not prefix:
                raise
            raise type(exc)(prefix + exc.field, exc.message) from None

    def to_dict(self) -> dict:
        out = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if value is not None or f.metadata.get("keep_none"):
                out[f.name] = _plain(value)
        return out

    def to_bytes(self) -> bytes:
        return pack(self.to_dict())

    @classmethod
    def from_bytes(cls, payload: bytes):
        return cls.from_dict(unpack(payload))

    @classmethod
    def pack_trusted(cls, **values: Any) -> bytes:
        """msgpack of values this stack's own code made, of the wire's types (a solver's reply on
        a hot path, where validation cost 10x the packing): the names are checked against the
        class (TypeError), the values are not; the receiver validates them, as every input."""
        if cls not in _NAMES:  # (every field name, the required ones)
            _NAMES[cls] = (
                frozenset(f.name for f in fields(cls)),
                frozenset(f.name for f in fields(cls) if f.default is MISSING),
            )
        names, required = _NAMES[cls]
        if not names.issuperset(values) or not required.issubset(values):
            raise TypeError(
                f"{cls.__name__}: fields {sorted(values)}; expected {sorted(names)}, "
                f"{sorted(required)} required"
            )
        return pack(values)


_NAMES: dict[type, tuple[frozenset, frozenset]] = {}
