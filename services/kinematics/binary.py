"""arm/ik batches with their arrays as bytes (ours, an addition to contract 1).

For 10k poses the lists of a msgpack request and reply cost more than the IK: every float is a
Python object on both sides. Here the arrays travel as little-endian bytes, the way numpy holds
them (`hybrid_arm.client.Arm.ik_batch` uses it):

    request  {"arrays": {"position": N*3 float64, and "orientation": N*4 float64 or
                         "pitch": N float64 [+ "roll": N float64]},
              "step": m (optional, every pose), "max_solutions": int (optional, every pose)}
    reply    {"solutions": M*6 float64, "counts": N uint32, "reasons": [N str]}

Pose i's solutions are rows sum(counts[:i]) .. sum(counts[:i+1]) of `solutions`, best first;
`reasons[i]` is "" when it has some. The values are checked as a list batch's are; an error
names the array and the pose, e.g. `arrays.orientation[17]`.
"""

from __future__ import annotations

import math

import msgpack
import numpy as np

from common.config import ArmModel
from common.errors import MessageError, TooLargeError
from common.fields import INT64_MAX, integer, number
from hybrid_arm.kinematics.core import IKResult
from services.kinematics.ik_requests import NO_CAP, PoseBatch

F64, U32 = np.dtype("<f8"), np.dtype("<u4")
KEY = "arrays"


def is_binary(data) -> bool:
    return isinstance(data, dict) and KEY in data


def _array(arrays: dict, name: str, width: int, n: int | None) -> np.ndarray:
    raw = arrays[name]
    if not isinstance(raw, (bytes, bytearray)):
        raise MessageError(
            f"{KEY}.{name}", f"expected bytes (float64, little-endian), got {type(raw).__name__}"
        )
    row = width * F64.itemsize
    if len(raw) % row or not raw:
        raise MessageError(
            f"{KEY}.{name}",
            f"expected a non-empty multiple of {row} bytes ({width} float64 a pose), "
            f"got {len(raw)}",
        )
    a = (
        np.frombuffer(raw, dtype=F64).reshape(-1, width)
        if width > 1
        else np.frombuffer(raw, dtype=F64)
    )
    if n is not None and len(a) != n:
        raise MessageError(
            f"{KEY}.{name}", f"expected {n} poses (as in {KEY}.position), got {len(a)}"
        )
    return a.astype(float)  # native, writable


def parse_arrays(data: dict, model: ArmModel) -> PoseBatch:
    """A PoseBatch from a binary request, every value checked; MessageError names the field."""
    arrays = data[KEY]
    if not isinstance(arrays, dict):
        raise MessageError(KEY, f"expected a map of byte arrays, got {type(arrays).__name__}")
    if "position" not in arrays:
        raise MessageError(f"{KEY}.position", "missing (required)")
    raw = arrays["position"]
    if isinstance(raw, (bytes, bytearray)) and len(raw) // (3 * F64.itemsize) > model.max_batch:
        raise TooLargeError(
            f"{KEY}.position",
            f"{len(raw) // (3 * F64.itemsize)} poses exceed the maximum of {model.max_batch}",
        )
    position = _array(arrays, "position", 3, None)
    n = len(position)
    full = "orientation" in arrays
    if full == ("pitch" in arrays):
        raise MessageError(
            f"{KEY}.orientation",
            "give exactly one of orientation (full poses) and pitch (yaw free)",
        )
    if full and "roll" in arrays:
        raise MessageError(f"{KEY}.roll", "roll goes with pitch, not with a full orientation")
    nan = np.full(n, math.nan)
    orientation = _array(arrays, "orientation", 4, n) if full else np.full((n, 4), math.nan)
    pitch = nan if full else _array(arrays, "pitch", 1, n)
    roll = _array(arrays, "roll", 1, n) if "roll" in arrays else np.zeros(n)
    step = (
        number(model.min_step_m)("step", data["step"])
        if data.get("step") is not None
        else model.default_step_m
    )
    cap = (
        integer(1, INT64_MAX)("max_solutions", data["max_solutions"])
        if data.get("max_solutions") is not None
        else None
    )
    batch = PoseBatch(
        position=position,
        full=np.full(n, full),
        orientation=orientation,
        pitch=pitch,
        roll=roll,
        step=np.full(n, float(step)),
        seed=None,
        max_solutions=None if cap is None else np.full(n, min(cap, NO_CAP), dtype=np.int64),
    )
    _check_values(batch)
    return batch


def _check_values(b: PoseBatch) -> None:
    with np.errstate(invalid="ignore"):
        checks = [("position", ~np.isfinite(b.position).all(axis=1), "expected finite numbers")]
        if b.full[0]:
            norm = np.linalg.norm(b.orientation, axis=1)
            checks.append(
                (
                    "orientation",
                    ~(np.isfinite(b.orientation).all(axis=1) & (np.abs(norm - 1.0) <= 1e-6)),
                    "expected a unit quaternion [x, y, z, w] (to 1e-6)",
                )
            )
        else:
            checks.append(
                ("pitch", ~(np.abs(b.pitch) <= math.pi / 2), "expected -pi/2 <= pitch <= pi/2")
            )
        checks.append(("roll", ~np.isfinite(b.roll), "expected a finite number"))
    for name, bad, what in checks:
        hits = np.flatnonzero(bad)
        if len(hits):
            raise MessageError(f"{KEY}.{name}[{int(hits[0])}]", what)


class BinaryReply:
    """The reply, built a chunk of poses at a time."""

    def __init__(self):
        self.solutions: list[bytes] = []
        self.counts: list[bytes] = []
        self.reasons: list[str] = []

    def add(self, result: IKResult) -> None:
        self.solutions.append(np.ascontiguousarray(result.joints, dtype=F64).tobytes())
        self.counts.append(np.diff(result.bounds()).astype(U32).tobytes())
        self.reasons.extend(result.reasons.tolist())

    def to_bytes(self) -> bytes:
        return msgpack.packb(
            {
                "solutions": b"".join(self.solutions),
                "counts": b"".join(self.counts),
                "reasons": self.reasons,
            },
            use_bin_type=True,
        )
