"""The client's exceptions: one per contract error code under one base, plus the ways a call can
fail without an answer (nothing answered, the router went away, the client was closed)."""

from __future__ import annotations

from common.errors import ArmError, RemoteError, ServiceUnavailable


class ArmClientError(ArmError):
    """Base of every error the client raises."""


class RequestError(ArmClientError, RemoteError):
    """A service refused a request; `code` is the contract's error code, `field` the field it
    named (the text before the first ':' of its message), `message` what it said."""

    code = "internal"

    def __init__(self, message: str, field: str | None = None):
        Exception.__init__(self, f"{self.code}: {message}")
        self.message = message
        self.field = field if field is not None else _field_of(message)


class BadRequest(RequestError):
    code = "bad_request"


class TooLarge(RequestError):
    code = "too_large"


class NotReady(RequestError):
    code = "not_ready"


class InvalidTransition(RequestError):
    code = "invalid_transition"


class Busy(RequestError):
    code = "busy"


class Collision(RequestError):
    code = "collision"


class NoPath(RequestError):
    code = "no_path"


class Internal(RequestError):
    code = "internal"


class GoalRefused(ArmClientError):
    """A goal was refused with a normal reply: `reason` is its code, `message` what and where."""

    def __init__(self, reason: str, message: str):
        super().__init__(f"goal refused: {reason}: {message}")
        self.reason, self.message = reason, message


class GoalLost(ArmClientError):
    """The goal's service went away or restarted while the goal ran: its end is unknown."""


class Unavailable(ArmClientError, ServiceUnavailable):
    """Nothing answered on a key expression within the timeout."""


class Disconnected(ArmClientError):
    """The client has no router: the stack is unreachable (the session reconnects by itself)."""


class IncompatibleStack(ArmClientError):
    """The stack speaks another version of the contract."""


class ClientClosed(ArmClientError):
    """A call on a client that was closed."""


class ArgumentError(ArmClientError, ValueError):
    """A call's argument is invalid; checked before anything is sent. `field` names it."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.field, self.message = field, message


BY_CODE: dict[str, type[RequestError]] = {
    cls.code: cls
    for cls in (
        BadRequest,
        TooLarge,
        NotReady,
        InvalidTransition,
        Busy,
        Collision,
        NoPath,
        Internal,
    )
}


def _field_of(message: str) -> str | None:
    head, sep, _ = message.partition(":")
    return head.strip() if sep and " " not in head.strip() else None


def from_reply(code: str, message: str) -> RequestError:
    return BY_CODE.get(code, Internal)(message)
