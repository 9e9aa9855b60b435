"""The project's small exception tree.

Every error that reaches a user names what was wrong (a config field, a message field) so
it can be fixed without reading the code.
"""


class ArmError(Exception):
    """Base of every error this project raises on purpose."""


class ConfigError(ArmError):
    """A configuration file or value is invalid; `field` is its dotted path."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


class MessageError(ArmError):
    """A message failed validation; `field` names it and `code` is the contract's error code."""

    code = "bad_request"

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}" if field else message)
        self.field = field
        self.message = message


class TooLargeError(MessageError):
    code = "too_large"


class NotReadyError(MessageError):
    """A valid request that the service cannot take now (wrong mode, drives not enabled)."""

    code = "not_ready"


class InvalidTransitionError(MessageError):
    """A mode request that the current mode does not allow; the message names those it does."""

    code = "invalid_transition"


class ServiceUnavailable(ArmError):
    """Nothing answered on a key expression within the timeout."""


class RemoteError(ArmError):
    """A queryable answered with an error reply."""

    def __init__(self, code: str, message: str):
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message
