"""docs/protocol.md is generated from the message classes: stale is a failure."""

from common import protocol_doc
from common.messages import ERROR_CODES
from common.schemas import MESSAGE_BY_KEY


def test_the_protocol_reference_is_current():
    assert protocol_doc.main(["--check"]) == 0, "run: python -m common.protocol_doc --write"


def test_every_published_key_and_error_code_is_in_the_reference():
    text = protocol_doc.render()
    for key in MESSAGE_BY_KEY:
        assert f"`arm/{key}`" in text, key
    for code in ERROR_CODES:
        assert f"| `{code}` |" in text, code
    for cls in protocol_doc.MESSAGES:
        assert f"### {cls.__name__}\n" in text
