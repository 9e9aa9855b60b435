"""arm/ik's batch form for the client: many poses as byte arrays in one request, the solutions
back as views of one array (the wire form is services/kinematics/binary.py's)."""

from __future__ import annotations

from typing import Any

import numpy as np

from hybrid_arm.client import errors
from hybrid_arm.client.types import IKResult, _floats

F64, U32 = np.dtype("<f8"), np.dtype("<u4")


def ik_batch_request(
    positions, orientations, pitch, roll, max_solutions: int | None, step: float | None
) -> dict[str, Any]:
    """The request for `positions` (n, 3) with `orientations` (n, 4), or with `pitch` (a number
    or n numbers; `roll` likewise); ArgumentError naming the field for anything else."""
    positions = _floats(positions, "positions", (3,)).reshape(-1, 3)
    n = len(positions)
    if (orientations is None) == (pitch is None):
        raise errors.ArgumentError("orientations", "give exactly one of orientations and pitch")
    arrays = {"position": positions.astype(F64).tobytes()}  # as bytes: no list of floats either way
    if orientations is not None:
        quats = _floats(orientations, "orientations", (4,)).reshape(-1, 4)
        if len(quats) != n:
            raise errors.ArgumentError(
                "orientations", f"expected {n} quaternions, got {len(quats)}"
            )
        if np.abs(np.linalg.norm(quats, axis=1) - 1.0).max(initial=0.0) > 1e-6:
            raise errors.ArgumentError("orientations", "expected unit quaternions [x, y, z, w]")
        arrays["orientation"] = quats.astype(F64).tobytes()
    for name, value in (("pitch", pitch), ("roll", roll)):
        if value is not None:
            column = _floats(np.atleast_1d(value)[:, None], name, (1,))[:, 0]
            if len(column) not in (1, n):
                raise errors.ArgumentError(name, f"expected one number or {n}, got {len(column)}")
            if name == "pitch" and np.abs(column).max() > np.pi / 2:
                raise errors.ArgumentError(name, "expected -pi/2 <= pitch <= pi/2")
            arrays[name] = np.broadcast_to(column, (n,)).astype(F64).tobytes()
    request: dict[str, Any] = {"arrays": arrays}
    if max_solutions is not None:
        request["max_solutions"] = max_solutions
    if step is not None:
        request["step"] = step
    return request


def ik_batch_results(reply: dict) -> list[IKResult]:
    """The reply's solutions per pose: views of one (total, 6) array, with their reasons."""
    rows = np.frombuffer(reply["solutions"], dtype=F64).reshape(-1, 6)
    ends = np.cumsum(np.frombuffer(reply["counts"], dtype=U32)).tolist()
    starts = [0] + ends[:-1]  # views of one array, not n small ones
    return [IKResult(rows[a:b], r) for a, b, r in zip(starts, ends, reply["reasons"])]
