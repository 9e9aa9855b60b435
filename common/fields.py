"""Field validators for messages and config files: each returns the clean value or raises an
error naming the field (a message's path inside a batch, e.g. `poses[3].position`; a config
file's dotted path, e.g. `timing.mode_period_s`). The error class is a parameter: MessageError
(the default: messages) or ConfigError (config files, read with `config_value`). Each carries
the JSON Schema of what it accepts as `.schema` (the recorder's MCAP schemas come from these)."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, TypeVar

from common.errors import ArmError, ConfigError, MessageError

MISSING = object()
T = TypeVar("T")
Validator = Callable[[str, Any], Any]
ErrorClass = type[ArmError]  # constructed as error(field, message)


def _with_schema(check: Callable[[str, Any], T], schema: dict) -> Callable[[str, Any], T]:
    """The validator, carrying the JSON Schema of what it accepts as `.schema`."""
    check.schema = schema  # type: ignore[attr-defined]
    return check


def _type_name(value: Any) -> str:
    return type(value).__name__


def _short(value: Any, limit: int = 80) -> str:
    """repr(value) cut to `limit` characters: an error never echoes a 1 MB string whole."""
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


def number(
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    error: ErrorClass = MessageError,
) -> Validator:
    """A finite real number (int or float, not bool) within [lo, hi] (or (lo, hi] if lo_open)."""

    def check(name: str, value: Any) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise error(name, f"expected a number, got {_type_name(value)}")
        value = float(value)
        if not math.isfinite(value):
            raise error(name, f"expected a finite number, got {value}")
        if lo is not None and (value <= lo if lo_open else value < lo):
            raise error(name, f"expected {'>' if lo_open else '>='} {lo:g}, got {value:g}")
        if hi is not None and value > hi:
            raise error(name, f"expected <= {hi:g}, got {value:g}")
        return value

    return _with_schema(
        check,
        {
            "type": "number",
            **({} if lo is None else {"exclusiveMinimum" if lo_open else "minimum": lo}),
            **({} if hi is None else {"maximum": hi}),
        },
    )


INT64_MAX = 2**63 - 1  # stamps, sequence numbers and counters are signed 64-bit on the wire


def integer(
    lo: int | None = None, hi: int | None = INT64_MAX, error: ErrorClass = MessageError
) -> Validator:
    """An int (not bool) within [lo, hi]; by default at most INT64_MAX, so every stamp, seq and
    count fits the 64-bit fields of an MCAP record or a numpy array."""

    def check(name: str, value: Any) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise error(name, f"expected an integer, got {_type_name(value)}")
        if lo is not None and value < lo:
            raise error(name, f"expected an integer >= {lo}, got {_short(value)}")
        if hi is not None and value > hi:
            raise error(name, f"expected an integer <= {hi}, got {_short(value)}")
        return value

    return _with_schema(
        check,
        {
            "type": "integer",
            **({} if lo is None else {"minimum": lo}),
            **({} if hi is None else {"maximum": hi}),
        },
    )


def flag(error: ErrorClass = MessageError) -> Validator:
    """true or false (not 0 or 1)."""

    def check(name: str, value: Any) -> bool:
        if not isinstance(value, bool):
            raise error(name, f"expected true or false, got {_type_name(value)}")
        return value

    return _with_schema(check, {"type": "boolean"})


boolean = flag()


def text(
    choices: tuple[str, ...] | None = None,
    max_len: int | None = None,
    error: ErrorClass = MessageError,
) -> Validator:
    def check(name: str, value: Any) -> str:
        if not isinstance(value, str):
            raise error(name, f"expected a string, got {_type_name(value)}")
        if max_len is not None and len(value) > max_len:
            raise error(name, f"expected at most {max_len} characters, got {len(value)}")
        if choices is not None and value not in choices:
            raise error(name, f"expected one of {', '.join(choices)}, got {_short(value)}")
        return value

    return _with_schema(
        check,
        {
            "type": "string",
            **({} if choices is None else {"enum": list(choices)}),
            **({} if max_len is None else {"maxLength": max_len}),
        },
    )


def vector(length: int, error: ErrorClass = MessageError) -> Validator:
    """A list of exactly `length` finite numbers, returned as a tuple of floats."""

    def check(name: str, value: Any) -> tuple[float, ...]:
        if not isinstance(value, (list, tuple)):
            raise error(name, f"expected a list of {length} numbers, got {_type_name(value)}")
        if len(value) != length:
            raise error(name, f"expected {length} numbers, got {len(value)}")
        out = []
        for i, item in enumerate(value):
            if isinstance(item, bool) or not isinstance(item, (int, float)):
                raise error(f"{name}[{i}]", f"expected a number, got {_type_name(item)}")
            if not math.isfinite(item):
                raise error(f"{name}[{i}]", f"expected a finite number, got {item}")
            out.append(float(item))
        return tuple(out)

    return _with_schema(
        check,
        {
            "type": "array",
            "items": {"type": "number"},
            "minItems": length,
            "maxItems": length,
        },
    )


def text_list(
    length: int | None = None,
    choices: tuple[str, ...] | None = None,
    error: ErrorClass = MessageError,
) -> Validator:
    """A list of strings, of `length` when given, each one of `choices` when given."""

    def check(name: str, value: Any) -> tuple[str, ...]:
        if not isinstance(value, (list, tuple)) or (length is not None and len(value) != length):
            raise error(name, f"expected a list of {length or 'any number of'} strings")
        for i, item in enumerate(value):
            if not isinstance(item, str):
                raise error(f"{name}[{i}]", f"expected a string, got {_type_name(item)}")
            if choices is not None and item not in choices:
                raise error(
                    f"{name}[{i}]", f"expected one of {', '.join(choices)}, got {_short(item)}"
                )
        return tuple(value)

    items_schema = {"type": "string", **({} if choices is None else {"enum": list(choices)})}
    return _with_schema(
        check,
        {
            "type": "array",
            "items": items_schema,
            **({} if length is None else {"minItems": length, "maxItems": length}),
        },
    )


def optional(validator: Validator) -> Validator:
    """None is accepted and kept as None."""

    def check(name: str, value: Any) -> Any:
        return None if value is None else validator(name, value)

    return _with_schema(check, {"anyOf": [getattr(validator, "schema", {}), {"type": "null"}]})


def items(name: str, value: Any, max_len: int | None = None) -> list:
    """A non-empty list, optionally bounded (the bound is the contract's too_large)."""
    from common.errors import TooLargeError

    if not isinstance(value, (list, tuple)):
        raise MessageError(name, f"expected a list, got {_type_name(value)}")
    if not value:
        raise MessageError(name, "expected at least one item")
    if max_len is not None and len(value) > max_len:
        raise TooLargeError(name, f"{len(value)} items exceed the maximum of {max_len}")
    return list(value)


def mapping(name: str, value: Any) -> dict:
    """A map with string keys, kept as it is (a request recorded whole)."""
    if not isinstance(value, dict) or not all(isinstance(k, str) for k in value):
        raise MessageError(name, f"expected a map with string keys, got {_type_name(value)}")
    return value


mapping.schema = {"type": "object"}  # type: ignore[attr-defined]


def config_value(data: dict, path: str, check: Validator, default: Any = MISSING) -> Any:
    """The value at the dotted `path` of a config file's tables, checked by `check` (built with
    error=ConfigError); `default` when it is missing and a default is given, else a ConfigError
    naming the path ("missing"), as for a table on the way that is not a table."""
    node: Any = data
    parts = path.split(".")
    for depth, part in enumerate(parts):
        if not isinstance(node, dict):
            raise ConfigError(".".join(parts[:depth]), f"expected a table, got {_type_name(node)}")
        if part not in node:
            if default is not MISSING:
                return default
            raise ConfigError(path, "missing")
        node = node[part]
    return check(path, node)


def table(name: str, value: Any) -> dict:
    """A config file's table (a TOML section)."""
    if not isinstance(value, dict):
        raise ConfigError(name, f"expected a table, got {_type_name(value)}")
    return value


table.schema = {"type": "object"}  # type: ignore[attr-defined]

#: Config checks used everywhere: a finite number, one > 0 (seconds, lengths, rates).
config_number = number(error=ConfigError)
config_positive = number(0.0, lo_open=True, error=ConfigError)
