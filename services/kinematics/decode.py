"""A large batch request decoded a pose at a time.

`msgpack.unpackb` of a 100,000-pose request (8.7 MB) is one C call of ~100 ms (more on a
loaded machine) that holds the GIL throughout: the quick lane and the tool thread wait for
it. Here the top-level map and the `poses` array are walked with `msgpack.Unpacker`, one pose
per call, so other threads get the GIL in between. The result equals `unpack(payload)` for
every payload it accepts; anything else (not a map, `poses` not an array, trailing bytes, bad
msgpack) is left to `unpack` and the usual validation, which name the problem. One difference:
an array longer than the batch maximum is refused `too_large` as soon as its header is read,
before its items (and whatever follows) are decoded.
"""

from __future__ import annotations

from typing import Any

import msgpack

from common.errors import TooLargeError
from common.messages import unpack

_FALLBACK = object()


def unpack_batch(payload: bytes, key: str, max_len: int) -> Any:
    """`unpack(payload)`, walking `key`'s array item by item; TooLargeError naming `key` when the
    array is longer than `max_len` (before decoding its items)."""
    out = _walk(payload, key, max_len)
    return unpack(payload) if out is _FALLBACK else out


def _walk(payload: bytes, key: str, max_len: int):
    unpacker = msgpack.Unpacker(raw=False, strict_map_key=True, max_buffer_size=len(payload) + 1)
    unpacker.feed(payload)
    try:
        out = {}
        for _ in range(unpacker.read_map_header()):
            name = unpacker.unpack()
            if name == key and not isinstance(name, bool):
                n = unpacker.read_array_header()
                if n > max_len:
                    raise TooLargeError(
                        key, f"{n} items exceed the maximum of {max_len}"
                    )  # as fields.items
                out[name] = [unpacker.unpack() for _ in range(n)]
            else:
                out[name] = unpacker.unpack()
        if unpacker.tell() != len(payload):  # trailing bytes: unpack names them
            return _FALLBACK
        return out
    except TooLargeError:
        raise
    except Exception:  # not a map, not an array, bad msgpack: the usual path names it
        return _FALLBACK
