"""The one query for armctl and the tests: hybrid_arm.client's own (one request, one decoded
reply; the contract's errors as exceptions that are also common.errors.RemoteError, and
ServiceUnavailable when nothing answers). Commands use armctl.connect.call / ask around it."""

from hybrid_arm.client.query import query

__all__ = ["query"]
