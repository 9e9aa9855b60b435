"""The one query of armctl and the client: common.query's request and decoded reply, with the
contract's errors raised as the client's exceptions (errors.py)."""

from __future__ import annotations

from typing import Any

import zenoh

from common import query as common_query
from hybrid_arm.client import errors

DEFAULT_TIMEOUT_S = common_query.DEFAULT_TIMEOUT_S


def query(
    session: zenoh.Session, key: str, request: Any, timeout_s: float = DEFAULT_TIMEOUT_S
) -> Any:
    """One request (msgpack of `request`, or bytes as they are) to the queryable on `key`; its
    decoded reply. Raises the contract's error as an exception (errors.py) and Unavailable when
    nothing answers."""
    return common_query.query(
        session,
        key,
        request,
        timeout_s,
        refused=errors.from_reply,
        unavailable=errors.Unavailable,
    )
