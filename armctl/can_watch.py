"""What `armctl can monitor` sees on the bus, pure (frames in, events out, no I/O): each watched
node's heartbeats (NMT state names, lost when silent too long), EMCYs decoded, NMT commands and
error frames, as events (dicts), their one-line text, and a summary.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import can

from armctl.can_codec import NMT_COMMANDS, decode_emcy, nmt_state_name

SILENT_PERIODS = 3  # a heartbeat this many periods late is reported lost ...
SILENT_MIN_S = 0.3  # ... and never sooner than this (a loaded host, a slow first period)


@dataclass
class NodeSeen:
    node: int
    state: str | None = None
    heartbeats: int = 0
    first_s: float = 0.0
    last_s: float = 0.0
    emcys: int = 0
    last_emcy: dict | None = None
    lost: bool = False

    @property
    def period_s(self) -> float | None:
        return (self.last_s - self.first_s) / (self.heartbeats - 1) if self.heartbeats > 1 else None


@dataclass
class BusWatch:
    """Heartbeat, EMCY and NMT frames of the watched nodes, as events (dicts)."""

    nodes: frozenset[int]
    warning_codes: frozenset[int] = frozenset()  # the bridge's EMCY warnings (no stop)
    seen: dict[int, NodeSeen] = field(default_factory=dict)
    frames: int = 0
    sync: int = 0
    error_frames: int = 0

    def frame(self, msg: can.Message, t_s: float) -> list[dict]:
        self.frames += 1
        if msg.is_error_frame:
            self.error_frames += 1
            return [
                {
                    "event": "error_frame",
                    "t_s": t_s,
                    "id": msg.arbitration_id,
                    "data": bytes(msg.data).hex(),
                }
            ]
        if msg.is_extended_id or msg.is_remote_frame:
            return []
        cob, base, nid = msg.arbitration_id, msg.arbitration_id & 0x780, msg.arbitration_id & 0x7F
        if cob == 0x080:
            self.sync += 1
            return []
        if cob == 0 and len(msg.data) >= 2:
            target = msg.data[1]
            return [
                {
                    "event": "nmt",
                    "t_s": t_s,
                    "command": NMT_COMMANDS.get(msg.data[0], f"0x{msg.data[0]:02X}"),
                    "node": target or "all",
                }
            ]
        if nid not in self.nodes:
            return []
        if base == 0x700 and len(msg.data) >= 1:
            return self._heartbeat(nid, msg.data[0], t_s)
        if base == 0x080:
            emcy = decode_emcy(nid, bytes(msg.data))
            emcy["class"] = (
                "reset"
                if emcy["code"] == 0
                else "warning"
                if emcy["code"] in self.warning_codes
                else "error"
            )
            node = self._node(nid)
            node.emcys, node.last_emcy = node.emcys + 1, emcy
            return [{"event": "emcy", "t_s": t_s, **emcy}]
        return []

    def _node(self, nid: int) -> NodeSeen:
        return self.seen.setdefault(nid, NodeSeen(nid))

    def _heartbeat(self, nid: int, byte: int, t_s: float) -> list[dict]:
        node = self._node(nid)
        state = nmt_state_name(byte)
        events = []
        if byte == 0:
            events.append({"event": "bootup", "t_s": t_s, "node": nid})
            node.heartbeats = 0  # a rebooted node's period starts again
        elif node.state != state or node.lost or node.heartbeats == 0:
            events.append(
                {
                    "event": "heartbeat",
                    "t_s": t_s,
                    "node": nid,
                    "state": state,
                    "previous": node.state,
                }
            )
        if node.heartbeats == 0:
            node.first_s = t_s
        node.state, node.last_s, node.lost = state, t_s, False
        node.heartbeats += 1
        return events

    def silence(self, t_s: float) -> list[dict]:
        """Nodes whose heartbeats stopped: one event each until they come back."""
        events = []
        for node in self.seen.values():
            period = node.period_s
            if node.lost or period is None:
                continue
            if t_s - node.last_s > max(SILENT_PERIODS * period, SILENT_MIN_S):
                node.lost = True
                events.append(
                    {
                        "event": "heartbeat_lost",
                        "t_s": t_s,
                        "node": node.node,
                        "silent_s": round(t_s - node.last_s, 3),
                        "last_state": node.state,
                    }
                )
        return events

    def summary(self, duration_s: float) -> dict:
        nodes = [
            {
                "node": n.node,
                "state": "LOST" if n.lost else n.state,
                "heartbeats": n.heartbeats,
                "period_ms": None if n.period_s is None else round(n.period_s * 1000, 1),
                "emcys": n.emcys,
                "last_emcy": n.last_emcy,
            }
            for n in sorted(self.seen.values(), key=lambda n: n.node)
        ]
        return {
            "event": "summary",
            "duration_s": round(duration_s, 3),
            "frames": self.frames,
            "sync_hz": round(self.sync / duration_s, 1) if duration_s > 0 else 0.0,
            "error_frames": self.error_frames,
            "nodes": nodes,
        }


def event_text(e: dict) -> str:
    t = f"{e['t_s']:8.3f} s"
    kind = e["event"]
    if kind == "heartbeat":
        was = f" (was {e['previous']})" if e["previous"] else ""
        return f"{t}  node {e['node']:3d}  {e['state']}{was}"
    if kind == "bootup":
        return (
            f"{t}  node {e['node']:3d}  BOOT-UP"
            " (the node (re)started: defaults, PRE-OPERATIONAL next)"
        )
    if kind == "heartbeat_lost":
        return (
            f"{t}  node {e['node']:3d}  heartbeat LOST"
            f" ({e['silent_s']:.2f} s silent, last {e['last_state']})"
        )
    if kind == "emcy":
        bits = ", ".join(e["register_bits"]) or "none"
        return (
            f"{t}  node {e['node']:3d}  EMCY {e['class']} 0x{e['code']:04X} {e['text']};"
            f" error register 0x{e['error_register']:02X} ({bits});"
            f" manufacturer [{e['manufacturer']}]"
        )
    if kind == "nmt":
        return f"{t}  NMT master: {e['command']} -> node {e['node']}"
    return f"{t}  error frame 0x{e['id']:X} [{e['data']}]"
