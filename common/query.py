"""The one query of the stack: a request to a queryable and its decoded reply.

The supervisor's drive commands, armctl and the client library (hybrid_arm/client) all ask
through `query`; they differ only in the exceptions they raise, given as parameters.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import zenoh

from common.errors import RemoteError, ServiceUnavailable
from common.messages import ENCODING, pack, unpack

DEFAULT_TIMEOUT_S = 5.0


def query(
    session: zenoh.Session,
    key: str,
    request: Any,
    timeout_s: float = DEFAULT_TIMEOUT_S,
    *,
    refused: Callable[[str, str], Exception] = RemoteError,
    unavailable: Callable[[str], Exception] = ServiceUnavailable,
) -> Any:
    """One request (msgpack of `request`, or bytes as they are) to the queryable on `key`; its
    decoded reply. An error reply raises `refused(code, message)` (a reply that is not an
    ErrorReply map: code "internal"), no reply within `timeout_s` raises `unavailable(text)`; a
    reply that is not msgpack raises MessageError."""
    payload = request if isinstance(request, bytes) else pack(request)
    for reply in session.get(key, payload=payload, encoding=ENCODING, timeout=timeout_s):
        if reply.ok is not None:
            return unpack(reply.ok.payload.to_bytes())
        err = unpack(reply.err.payload.to_bytes())
        if isinstance(err, dict):
            raise refused(str(err.get("error", "internal")), str(err.get("message", "")))
        raise refused("internal", repr(err))
    raise unavailable(f"nothing answered on {key} within {timeout_s:g} s")
