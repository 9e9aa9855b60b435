"""Request handling for arm/ik and arm/fk, and the tool pose from measured joints.

Bytes in, bytes out, no network: the queryables in `service.py` only move payloads. Every
bad request raises MessageError (or TooLargeError) naming the field.
"""

from __future__ import annotations

from dataclasses import dataclass

import msgpack
import numpy as np

from common.config import ArmModel
from common.errors import MessageError
from common.fields import items, vector
from common.messages import FKReply, IKReply, JointState, ToolState, batch_items, unpack
from hybrid_arm.kinematics.core import ArmKinematics, IKResult
from hybrid_arm.kinematics.rotations import matrix_to_quat, quat_to_matrix
from hybrid_arm.kinematics.single import solve_full_pose
from services.kinematics import binary
from services.kinematics.budget import Cost, RequestCaps, check, chunks, cost_of
from services.kinematics.decode import unpack_batch
from services.kinematics.ik_requests import PoseBatch, parse_poses, validated_request

#: Payloads larger than this are decoded a pose at a time (decode.py): one unpackb holds the GIL.
STREAM_DECODE_BYTES = 64 * 1024


@dataclass(frozen=True)
class IKJob:
    """A validated arm/ik request and what it will cost; `reply` is set when it was answered
    already (one full pose: cheaper to solve than to schedule)."""

    reply: bytes | None = None
    batch: PoseBatch | None = None
    candidates: np.ndarray | None = None  # (N,) per pose
    cost: Cost | None = None
    single: bool = False
    binary: bool = False  # arrays as bytes in and out (binary.py)


class KinematicsHandlers:
    def __init__(self, model: ArmModel, caps: RequestCaps = RequestCaps()):
        self.model, self.caps = model, caps
        self.kin = ArmKinematics(model)
        self._limits = (
            self.kin.lower.tolist(),
            self.kin.upper.tolist(),
        )  # for the scalar single-pose path

    # ------------------------------------------------------------------ arm/ik
    def ik(self, payload: bytes) -> bytes:
        return self.run(self.ik_job(payload))

    def ik_job(self, payload: bytes) -> IKJob:
        """Decode, validate and cost a request (cheap); raises MessageError, TooLargeError."""
        data = self._decode(payload, "poses")
        if binary.is_binary(data):
            return self._costed(binary.parse_arrays(data, self.model), binary.KEY, binary=True)
        poses = batch_items(data, "poses", self.model.max_batch)
        if poses is None:
            req = validated_request(data, "", self.model)
            if req.orientation is not None:  # one full pose: plain floats beat numpy here
                answer = solve_full_pose(
                    self.model,
                    *self._limits,
                    req.position,
                    req.orientation,
                    req.seed,
                    req.max_solutions,
                )
                if answer is not None:
                    return IKJob(reply=IKReply.pack_trusted(solutions=answer[0], reason=answer[1]))
            return self._costed(parse_poses([data], self.model, lambda i: ""), "step", single=True)
        return self._costed(parse_poses(poses, self.model), "poses")

    def _costed(
        self, batch: PoseBatch, field: str, single: bool = False, binary: bool = False
    ) -> IKJob:
        candidates = self.kin.candidate_counts(
            batch.position, batch.full, batch.orientation, batch.pitch, batch.step
        )
        cost = cost_of(candidates, batch.max_solutions)
        check(cost, self.caps, field)
        return IKJob(batch=batch, candidates=candidates, cost=cost, single=single, binary=binary)

    def run(self, job: IKJob) -> bytes:
        """Solve a costed job, a chunk of poses at a time, in order."""
        if job.reply is not None:
            return job.reply
        if job.single:
            return IKReply.pack_trusted(**self.solve(job.batch)[0])
        if job.binary:  # one mode for every pose: one solver call a chunk
            reply = binary.BinaryReply()
            solver = self._solve_full if job.batch.full[0] else self._solve_paper
            for start, stop in chunks(job.candidates, self.caps.chunk_candidates):
                reply.add(solver(job.batch.take(start, stop), slice(None)))
            return reply.to_bytes()
        # Packed a chunk at a time: the reply is held as bytes, not as lists of Python floats
        # (~5x the memory).
        packer = msgpack.Packer(use_bin_type=True)
        parts = [
            packer.pack_map_header(1),
            packer.pack("results"),
            packer.pack_array_header(len(job.batch)),
        ]
        for start, stop in chunks(job.candidates, self.caps.chunk_candidates):
            parts.extend(packer.pack(reply) for reply in self.solve(job.batch.take(start, stop)))
        return b"".join(parts)

    def solve(self, batch: PoseBatch) -> list[dict]:
        """Replies for validated poses, full poses and the paper's mode together, in input order."""
        out: list[dict | None] = [None] * len(batch)
        for idx, solver in (
            (np.flatnonzero(batch.full), self._solve_full),
            (np.flatnonzero(~batch.full), self._solve_paper),
        ):
            if len(idx) == len(batch):
                return _replies(solver(batch, slice(None)))
            if len(idx):
                for i, reply in zip(idx.tolist(), _replies(solver(batch, idx))):
                    out[i] = reply
        return out

    @staticmethod
    def _extras(b: PoseBatch, idx):
        return (
            None if b.seed is None else b.seed[idx],
            None if b.max_solutions is None else b.max_solutions[idx],
        )

    def _solve_full(self, b: PoseBatch, idx) -> IKResult:
        seed, cap = self._extras(b, idx)
        return self.kin.ik_pose(
            b.position[idx],
            quat_to_matrix(b.orientation[idx]),
            seed=seed,
            max_solutions=cap,
            step=b.step[idx],
        )

    def _solve_paper(self, b: PoseBatch, idx) -> IKResult:
        seed, cap = self._extras(b, idx)
        return self.kin.ik_pitch(
            b.position[idx],
            b.pitch[idx],
            b.roll[idx],
            step=b.step[idx],
            seed=seed,
            max_solutions=cap,
        )

    def _decode(self, payload: bytes, key: str):
        if len(payload) <= STREAM_DECODE_BYTES:
            return unpack(payload)
        return unpack_batch(payload, key, self.model.max_batch)

    # ------------------------------------------------------------------ arm/fk
    def fk(self, payload: bytes) -> bytes:
        data = self._decode(payload, "joints")
        if not isinstance(data, dict):
            raise MessageError("payload", f"expected a map, got {type(data).__name__}")
        if "joints" not in data:
            raise MessageError("joints", "missing (required)")
        raw = data["joints"]
        batch = (
            isinstance(raw, (list, tuple)) and len(raw) > 0 and isinstance(raw[0], (list, tuple))
        )
        rows = items("joints", raw, self.model.max_batch) if batch else [raw]
        joints = np.array(
            [_joint_row(f"joints[{i}]" if batch else "joints", r) for i, r in enumerate(rows)]
        )
        closes = self.kin.linkage_closes(joints)
        if not closes.all():
            bad = int(np.flatnonzero(~closes)[0])
            raise MessageError(
                f"joints[{bad}]" if batch else "joints",
                f"slider2 - slider1 must be within e2 +- 2 d1 "
                f"[{self.model.e2_m - 2 * self.model.d1_m:g}, "
                f"{self.model.e2_m + 2 * self.model.d1_m:g}] m "
                "for the linkage to close",
            )
        pos, rot = self.kin.fk(joints)
        quat = matrix_to_quat(rot)
        ok = self.kin.within_limits(joints)
        if batch:  # FKReply's fields, each a list over the batch
            return FKReply.pack_trusted(
                position=pos.tolist(), orientation=quat.tolist(), within_limits=ok.tolist()
            )
        return FKReply.pack_trusted(
            position=pos[0].tolist(), orientation=quat[0].tolist(), within_limits=bool(ok[0])
        )

    # ------------------------------------------------------------------ arm/state/tool
    def tool_state(self, payload: bytes) -> bytes:
        """arm/state/joints -> arm/state/tool, stamped with the measurement's time."""
        state = JointState.from_bytes(payload)
        joints = np.array([state.position])
        if not self.kin.linkage_closes(joints)[0]:
            raise MessageError("position", "sliders put the linkage out of reach")
        pos, rot = self.kin.fk(joints)
        return ToolState(
            stamp_ns=state.stamp_ns,
            position=tuple(pos[0].tolist()),
            orientation=tuple(matrix_to_quat(rot)[0].tolist()),
        ).to_bytes()


def _joint_row(name: str, row) -> tuple[float, ...]:
    return vector(6)(name, row)


def _replies(result: IKResult) -> list[dict]:
    """One IKReply map per pose (built as dicts: a batch has up to max_batch of them)."""
    rows = result.joints.tolist()
    bounds = result.bounds().tolist()
    reasons = result.reasons.tolist()
    return [
        {"solutions": rows[bounds[i] : bounds[i + 1]], "reason": reasons[i]}
        for i in range(len(reasons))
    ]
