"""arm/sim/** queryables: fault injection into the simulated drives (only with --sim).

Each takes `{"axis": NAME, ...}` and replies `{"axis": NAME, "state": CiA 402 state}`:
  arm/sim/emcy {"code": int}              the drive faults with that EMCY code
  arm/sim/heartbeat {"lost": bool}        stop (or resume) the drive's heartbeat
  arm/sim/freeze_encoder {"frozen": bool} position actual stops updating
  arm/sim/following_error {}              trip a following error
  arm/sim/bus_off {"off": bool}           the drive goes silent on the bus (off: false recovers)
"""

from __future__ import annotations

from common.config import JOINT_NAMES
from common.errors import MessageError
from common.fields import boolean, integer, text
from common.messages import pack, unpack
from common.service import answer


def _args(payload: bytes, **fields) -> dict:
    data = unpack(payload)
    if not isinstance(data, dict):
        raise MessageError("payload", "expected a map")
    out = {"axis": text(JOINT_NAMES)("axis", data.get("axis"))}
    for name, check in fields.items():
        if name not in data:
            raise MessageError(name, "missing (required)")
        out[name] = check(name, data[name])
    return out


def declare_sim_queryables(session, keys, sims) -> list:
    def action(fields, apply):
        def handle(payload: bytes) -> bytes:
            a = _args(payload, **fields)
            drive = sims[a["axis"]]
            apply(drive, a)
            return pack({"axis": a["axis"], "state": drive.state})

        return lambda q: answer(q, handle)

    table = {
        "emcy": action(
            {"code": integer(0, 0xFFFF)}, lambda d, a: d.inject_emcy(a["code"])
        ),  # 16-bit EMCY codes
        "heartbeat": action({"lost": boolean}, lambda d, a: d.lose_heartbeat(a["lost"])),
        "freeze_encoder": action({"frozen": boolean}, lambda d, a: d.freeze_encoder(a["frozen"])),
        "following_error": action({}, lambda d, a: d.inject_following_error()),
        "bus_off": action(
            {"off": boolean}, lambda d, a: d.bus_off(True) if a["off"] else d.recover()
        ),
    }
    return [session.declare_queryable(keys.sim(name), handler) for name, handler in table.items()]
