"""The one query of armctl and the client: a request to a queryable, its decoded reply, the
contract's errors as exceptions."""

from __future__ import annotations

from typing import Any

import zenoh

from common.messages import ENCODING, pack, unpack
from hybrid_arm.client import errors

DEFAULT_TIMEOUT_S = 5.0


def query(
    session: zenoh.Session, key: str, request: Any, timeout_s: float = DEFAULT_TIMEOUT_S
) -> Any:
    """One request (msgpack of `request`, or bytes as they are) to the queryable on `key`; its
    decoded reply. Raises the contract's error as an exception (errors.py) and Unavailable when
    nothing answers. The one query of armctl and the client."""
    payload = request if isinstance(request, bytes) else pack(request)
    for reply in session.get(key, payload=payload, encoding=ENCODING, timeout=timeout_s):
        if reply.ok is not None:
            return unpack(reply.ok.payload.to_bytes())
        err = unpack(reply.err.payload.to_bytes())
        if isinstance(err, dict):
            raise errors.from_reply(str(err.get("error", "internal")), str(err.get("message", "")))
        raise errors.Internal(repr(err))
    raise errors.Unavailable(f"nothing answered on {key} within {timeout_s:g} s")
