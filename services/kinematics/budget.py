"""What one arm/ik request may cost, known before any of the work starts. Pure.

The paper's mode makes a candidate per slider1 grid point, elbow and joint-3 branch: a pose
at the finest step (1e-4 m) makes ~44,000 and ~6,000 solutions (330 kB of reply), so a
request's size in bytes says nothing of its cost. `ArmKinematics.candidate_counts` counts the
candidates of every pose from the grid alone; a request over any cap below is refused with
`too_large` naming what to change. The caps hold for every client, the read-only viewer role
included (docs/kinematics.md, "Work per request").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.errors import TooLargeError

#: msgpack bytes of one solution (an array of six float64) and of a pose's reply framing.
SOLUTION_BYTES = 55
POSE_REPLY_BYTES = 48


@dataclass(frozen=True)
class RequestCaps:
    #: candidates made and checked per request (~0.4 us each: about a second of work).
    max_candidates: int = 2_000_000
    #: solutions a reply may hold, counted before solving as min(candidates, max_solutions)
    #: per pose; 400,000 lets every full-pose batch up to `ik.max_batch` (4 each) through.
    max_solutions: int = 400_000
    max_reply_bytes: int = 32 << 20
    #: solved at a time: bounds the memory of a request and the length of each numpy call
    #: (the GIL is held through one), so other threads get in between.
    chunk_candidates: int = 100_000
    #: requests up to this many candidates are answered in the quick lane, the rest in the bulk.
    quick_candidates: int = 50_000


@dataclass(frozen=True)
class Cost:
    candidates: int
    solutions: int  # at most, before solving
    reply_bytes: int  # at most, before solving


def cost_of(candidates: np.ndarray, max_solutions: np.ndarray | None) -> Cost:
    """The cost of poses with these candidate counts (N,) and caps (N,) (None: uncapped)."""
    sols = candidates if max_solutions is None else np.minimum(candidates, max_solutions)
    n_sols = int(sols.sum())
    return Cost(
        int(candidates.sum()), n_sols, n_sols * SOLUTION_BYTES + len(candidates) * POSE_REPLY_BYTES
    )


def check(cost: Cost, caps: RequestCaps, field: str) -> None:
    """Raise TooLargeError naming `field` when `cost` is over a cap."""
    hint = "fewer poses, a coarser step, or max_solutions"
    if cost.candidates > caps.max_candidates:
        raise TooLargeError(
            field,
            f"needs {cost.candidates:,} IK candidates, more than the {caps.max_candidates:,} "
            f"a request may take: use {hint}",
        )
    if cost.solutions > caps.max_solutions:
        raise TooLargeError(
            field,
            f"may return {cost.solutions:,} solutions, more than the {caps.max_solutions:,} "
            f"a reply may hold: use {hint}",
        )
    if cost.reply_bytes > caps.max_reply_bytes:
        raise TooLargeError(
            field,
            f"may need a reply of {cost.reply_bytes:,} bytes, more than "
            f"{caps.max_reply_bytes:,}: use {hint}",
        )


def chunks(candidates: np.ndarray, per_chunk: int) -> list[tuple[int, int]]:
    """[start, stop) pose ranges in order, each with about `per_chunk` candidates at most (one
    pose's worth over it)."""
    before = np.cumsum(candidates) - candidates
    ids = before // max(per_chunk, 1)
    starts = (
        np.flatnonzero(np.r_[True, ids[1:] != ids[:-1]]) if len(ids) else np.zeros(0, dtype=int)
    )
    stops = np.r_[starts[1:], len(ids)]
    return list(zip(starts.tolist(), stops.tolist()))
