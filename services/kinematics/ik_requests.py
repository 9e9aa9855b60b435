"""arm/ik requests -> arrays, fast for large batches, strict as `IKRequest`.

Each pose first goes through a cheap structural check (exact types from msgpack: lists of
ints/floats, one of orientation/pitch). Ranges, finiteness and quaternion norms are then
checked for the whole batch at once with numpy. Anything the cheap path does not accept, and
the first pose that fails a vectorized check, goes through `IKRequest.from_dict`, which
raises the MessageError naming the field. The fast path never accepts what `IKRequest` refuses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.config import ArmModel
from common.errors import MessageError
from common.messages import IKRequest

NO_CAP = np.iinfo(np.int64).max
_NAN6 = (math.nan,) * 6


def _is_number(v) -> bool:
    t = type(v)
    return t is float or t is int  # bool is not int here, as in IKRequest


def _is_vector(v, n: int) -> bool:
    return type(v) is list and len(v) == n and all(type(x) is float or type(x) is int for x in v)


@dataclass(frozen=True)
class PoseBatch:
    """Validated poses as arrays, in request order."""

    position: np.ndarray  # (N, 3)
    full: np.ndarray  # (N,) bool: orientation given (else pitch)
    orientation: np.ndarray  # (N, 4), NaN where pitch is given
    pitch: np.ndarray  # (N,), NaN where orientation is given
    roll: np.ndarray  # (N,)
    step: np.ndarray  # (N,) m
    seed: np.ndarray | None  # (N, 6), NaN rows for no seed; None when no pose has one
    max_solutions: np.ndarray | None  # (N,) int64, NO_CAP for none

    def __len__(self) -> int:
        return len(self.position)

    def take(self, start: int, stop: int) -> PoseBatch:
        """Poses [start, stop), as views."""
        sl = slice(start, stop)
        return PoseBatch(
            self.position[sl],
            self.full[sl],
            self.orientation[sl],
            self.pitch[sl],
            self.roll[sl],
            self.step[sl],
            None if self.seed is None else self.seed[sl],
            None if self.max_solutions is None else self.max_solutions[sl],
        )


def validated_request(data, prefix: str, model: ArmModel) -> IKRequest:
    """The slow, exact path: an IKRequest, or a MessageError naming the field."""
    req = IKRequest.from_dict(data, prefix)
    if req.step is not None and req.step < model.min_step_m:
        raise MessageError(prefix + "step", f"expected >= {model.min_step_m:g} m, got {req.step:g}")
    return req


def parse_poses(poses: list, model: ArmModel, prefix_of=lambda i: f"poses[{i}].") -> PoseBatch:
    position, orientation, pitch, roll, step, seed, cap = [], [], [], [], [], [], []
    has_seed: list[bool] = []
    any_cap = False
    default_step = model.default_step_m
    for i, d in enumerate(poses):
        if not _looks_valid(d):
            r = validated_request(d, prefix_of(i), model)  # raises, or d was valid after all
            d = {k: (list(v) if isinstance(v, tuple) else v) for k, v in r.to_dict().items()}
        position.append(d["position"])
        o = d.get("orientation")
        orientation.append(o if o is not None else (math.nan,) * 4)
        pitch.append(d["pitch"] if o is None else math.nan)
        roll.append(d.get("roll") or 0.0)
        st = d.get("step")
        step.append(default_step if st is None else st)
        s = d.get("seed")
        has_seed.append(s is not None)
        seed.append(s if s is not None else _NAN6)
        c = d.get("max_solutions")
        any_cap |= c is not None
        cap.append(c if c is not None else NO_CAP)
    batch = PoseBatch(
        position=np.array(position, dtype=float),
        full=np.isnan(np.array(pitch, dtype=float)),
        orientation=np.array(orientation, dtype=float),
        pitch=np.array(pitch, dtype=float),
        roll=np.array(roll, dtype=float),
        step=np.array(step, dtype=float),
        seed=np.array(seed, dtype=float) if any(has_seed) else None,
        max_solutions=np.array(cap, dtype=np.int64) if any_cap else None,
    )
    bad = _first_out_of_range(batch, model, np.array(has_seed))
    if bad is not None:
        validated_request(poses[bad], prefix_of(bad), model)
        raise MessageError(
            prefix_of(bad).rstrip("."), "invalid pose"
        )  # not reached: the line above names it
    return batch


def _looks_valid(d) -> bool:
    """Structure only; values are range-checked for the whole batch afterwards."""
    if type(d) is not dict or not _is_vector(d.get("position"), 3):
        return False
    o, p = d.get("orientation"), d.get("pitch")
    if o is not None:
        if p is not None or d.get("roll") is not None or not _is_vector(o, 4):
            return False
    elif not _is_number(p):
        return False
    for key in ("roll", "step"):
        v = d.get(key)
        if v is not None and not _is_number(v):
            return False
    s = d.get("seed")
    if s is not None and not _is_vector(s, 6):
        return False
    c = d.get("max_solutions")
    return c is None or (type(c) is int and 1 <= c <= NO_CAP)  # beyond int64: IKRequest names it


def _first_out_of_range(b: PoseBatch, model: ArmModel, has_seed: np.ndarray) -> int | None:
    """Index of the first pose whose values are out of range, or None."""
    with np.errstate(invalid="ignore"):
        norm = np.linalg.norm(b.orientation, axis=1)
        bad = ~np.isfinite(b.position).all(axis=1)
        bad |= b.full & ~(np.isfinite(b.orientation).all(axis=1) & (np.abs(norm - 1.0) <= 1e-6))
        bad |= ~b.full & ~(np.abs(b.pitch) <= math.pi / 2)
        bad |= ~np.isfinite(b.roll)
        bad |= ~(np.isfinite(b.step) & (b.step >= model.min_step_m))
        if b.seed is not None:
            bad |= has_seed & ~np.isfinite(b.seed).all(axis=1)
    hits = np.flatnonzero(bad)
    return int(hits[0]) if len(hits) else None
