"""Forward and inverse kinematics of the hybrid arm: pure numpy, no I/O, vectorized.

Frames and zeros (see docs/kinematics.md for the whole derivation):

* Frame A: origin on the rail axis at the home end, x along the rail, z up.
* The parallel part: carriage centres at x = slider1 < slider2; each carries a link of
  length d1 from a pivot at height h to an upper gear axis; the two gear axes are e2 apart
  and the 1:1 gears keep the platform parallel to the rail, so the linkage is symmetric:
      half = (slider2 - slider1 - e2) / 2
      C = (e3 + (slider1 + slider2) / 2,  e4,  h + e1 + sqrt(d1^2 - half^2))
  Frame {0} of the serial part sits at C with the axes of frame A.
* The serial part is Table I of the paper in Craig's modified DH convention, each link
  Rx(alpha_{i-1}) Tx(a_{i-1}) Rz(theta_i) Tz(d_i):
      1: (0,    0,  theta1, 0)    joint1 about the vertical axis through C
      2: (0,    d2, theta2, 0)    joint2 about a vertical axis d2 further out
      3: (pi/2, d3, theta3, 0)    joint3 pitches; theta3 = 0 points the roll axis straight down,
                                   +pi/2 points it horizontally outward along the arm
      4: (pi/2, 0,  theta4, d4)   joint4 rolls about its own axis; P is d4 along it
  All angles are positive counter-clockwise about their z axes (right-hand rule).
* Tool frame = frame {4}: origin at P, z the approach direction (the roll axis), x and y
  turned by joint4.

Inverse kinematics is derived from this FK. With phi = theta1 + theta2 and
rho = d3 + d4 sin(theta3), the end point is
      P = C + d2 (cos theta1, sin theta1, 0) + rho (cos phi, sin phi, 0) + (0, 0, -d4 cos theta3)
and the approach axis is (sin theta3 cos phi, sin theta3 sin phi, -cos theta3).
"""

from __future__ import annotations

import numpy as np

from common.config import ArmModel
from hybrid_arm.kinematics import differential
from hybrid_arm.kinematics.results import (
    EDGE_TOL,
    SINGULAR_SIN3,
    IKResult,
    ranked,
    reason_codes,
)
from hybrid_arm.kinematics.rotations import dh_link, rot_x, rot_z, wrap_once

_RX90 = rot_x(np.pi / 2)


def _roll(cos_phi, sin_phi, c3, s3, x_tool):
    """joint4 completing Rz(phi) Rx90 Rz(theta3) Rx90 Rz(theta4) = R, from R's x column.

    Rz(phi) Rx90 Rz(theta3) Rx90 has columns x' = Rz(phi)(c3, 0, s3) and y' = Rz(phi)(0, -1, 0),
    so theta4 = atan2(y' . x_tool, x' . x_tool).
    """
    x, y, z = x_tool[..., 0], x_tool[..., 1], x_tool[..., 2]
    along = cos_phi * x + sin_phi * y
    return np.arctan2(sin_phi * x - cos_phi * y, c3 * along + s3 * z)


class ArmKinematics:
    """FK, IK and the Jacobian of one arm model. Arrays in, arrays out; no I/O."""

    def __init__(self, model: ArmModel):
        self.model = model
        lower, upper = model.limits_array()
        self.lower = np.array(lower)
        self.upper = np.array(upper)
        m = model
        self.dh_table = (
            (0.0, 0.0, 0.0),
            (0.0, m.d2_m, 0.0),
            (np.pi / 2, m.d3_m, 0.0),
            (np.pi / 2, 0.0, m.d4_m),
        )

    # ------------------------------------------------------------------ parallel part
    def platform(self, slider1: np.ndarray, slider2: np.ndarray) -> np.ndarray:
        """Point C (N, 3) for carriage positions; NaN height where the linkage cannot close."""
        m = self.model
        half = (slider2 - slider1 - m.e2_m) / 2
        with np.errstate(invalid="ignore"):
            z = m.h_m + m.e1_m + np.sqrt(m.d1_m**2 - half**2)
        return np.stack([m.e3_m + (slider1 + slider2) / 2, np.full_like(z, m.e4_m), z], axis=-1)

    def linkage_closes(self, joints: np.ndarray) -> np.ndarray:
        """Whether |slider2 - slider1 - e2| <= 2 d1, i.e. FK is defined at all."""
        q = np.atleast_2d(joints)
        return np.abs(q[:, 1] - q[:, 0] - self.model.e2_m) <= 2 * self.model.d1_m

    # ------------------------------------------------------------------ FK
    def frames(self, joints: np.ndarray) -> list[np.ndarray]:
        """Transforms A->{0}, A->{1}, ..., A->{4} (each (N, 4, 4)) at joints (N, 6)."""
        q = np.atleast_2d(np.asarray(joints, dtype=float))
        t = np.zeros((len(q), 4, 4))
        t[:, :3, :3] = np.eye(3)
        t[:, :3, 3] = self.platform(q[:, 0], q[:, 1])
        t[:, 3, 3] = 1.0
        out = [t]
        for k, (alpha, a, d) in enumerate(self.dh_table):
            t = t @ dh_link(alpha, a, q[:, 2 + k], d)
            out.append(t)
        return out

    def fk(self, joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tool pose at joints (N, 6) or (6,): positions (N, 3) and rotations (N, 3, 3)."""
        t = self.frames(joints)[-1]
        return t[:, :3, 3], t[:, :3, :3]

    # ------------------------------------------------------------------ checks
    def constraint_masks(self, joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(within joint limits, carriage constraints hold) for joints (N, 6), with EDGE_TOL slack.

        Carriage constraints: slider1 before slider2 with at least the carriage width plus the
        minimum gap between centres, and the linkage no flatter than min_link_angle.
        """
        return self._masks(np.atleast_2d(joints).T)

    def _masks(self, qt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """constraint_masks on joint-major candidates (6, M); row by row is what keeps it fast."""
        limits = np.ones(qt.shape[1], dtype=bool)
        for row, lo, hi in zip(qt, self.lower - EDGE_TOL, self.upper + EDGE_TOL):
            limits &= row >= lo
            limits &= row <= hi
        spacing = qt[1] - qt[0]
        carriage = spacing >= self.model.min_carriage_spacing_m - EDGE_TOL
        carriage &= spacing <= self.model.max_carriage_spacing_m + EDGE_TOL
        return limits, carriage

    def within_limits(self, joints: np.ndarray) -> np.ndarray:
        limits, carriage = self.constraint_masks(joints)
        return limits & carriage

    # ------------------------------------------------------------------ IK
    def ik_pose(self, position, rotation, seed=None, max_solutions=None, step=None) -> IKResult:
        """Every discrete solution of full poses: positions (N, 3), rotations (N, 3, 3).

        Up to four per pose: two ways for joints 3 and 4 to reach the approach axis
        (theta3 and -theta3 with phi turned by pi), times two elbow branches (the sign of
        cos theta1). With the approach axis vertical the pose is redundant (joint1 + joint2
        and joint4 trade off), and the family along slider1 is returned as in `ik_pitch`.
        """
        p = np.atleast_2d(np.asarray(position, dtype=float))
        r = np.asarray(rotation, dtype=float).reshape(-1, 3, 3)
        n = len(p)
        approach = r[:, :, 2]
        horiz = np.hypot(approach[:, 0], approach[:, 1])
        singular = horiz < SINGULAR_SIN3
        if not singular.any():  # the common case: no copies of the inputs
            return self._finish([self._wrist_branches(p, r, np.arange(n))], n, seed, max_solutions)
        regular = np.flatnonzero(~singular)
        parts = [self._wrist_branches(p[regular], r[regular], regular)]
        sing = np.flatnonzero(singular)
        if len(sing):
            c3 = np.clip(-approach[sing, 2], -1.0, 1.0)
            steps = np.broadcast_to(
                np.asarray(self.model.default_step_m if step is None else step, dtype=float), (n,)
            )
            parts.append(
                self._family(
                    p[sing],
                    np.sign(c3),
                    np.zeros(len(sing)),
                    r[sing],
                    False,
                    np.zeros(len(sing)),
                    steps[sing],
                    sing,
                )
            )
        return self._finish(parts, n, seed, max_solutions)

    def ik_pitch(
        self, position, pitch, roll=0.0, step=None, seed=None, max_solutions=None
    ) -> IKResult:
        """The paper's mode: end point (N, 3), approach pitch (N,), tool roll (N,); yaw free.

        `pitch` is the elevation of the approach axis above the horizontal plane (positive up,
        within [-pi/2, pi/2]); `roll` turns the tool about its approach axis, 0 meaning the tool
        x axis lies in the vertical plane through the approach axis, on the upper side. The
        redundancy is resolved as in the paper: slider1 is traversed on the grid k * step
        (m), and every valid solution is returned, both elbow branches and both joint-3 branches.
        """
        p = np.atleast_2d(np.asarray(position, dtype=float))
        n = len(p)
        pitch = np.broadcast_to(np.asarray(pitch, dtype=float), (n,))
        roll = np.broadcast_to(np.asarray(roll, dtype=float), (n,))
        step = np.broadcast_to(
            np.asarray(self.model.default_step_m if step is None else step, dtype=float), (n,)
        )
        r0 = _RX90 @ rot_z(np.pi / 2 + pitch) @ _RX90 @ rot_z(roll)
        c3 = -np.sin(pitch)
        s3 = np.cos(pitch)
        both = s3 > SINGULAR_SIN3  # at pitch = +-pi/2 the two joint-3 branches coincide
        idx = np.arange(n)
        rows = np.concatenate([idx, idx[both]])
        s3_rows = np.concatenate([s3, -s3[both]])
        delta = np.concatenate([np.zeros(n), np.full(both.sum(), np.pi)])
        part = self._family(p[rows], c3[rows], s3_rows, r0[rows], True, delta, step[rows], rows)
        return self._finish([part], n, seed, max_solutions)

    def ik_branches(self, position, rotation) -> tuple[np.ndarray, np.ndarray]:
        """The four regular branches of full poses in a fixed order, for following a path on
        one branch: joints (N, 4, 6) and valid (N, 4) (geometry, joint limits, carriages).
        Branch b is (joint-3 branch b // 2, elbow b % 2); poses with a vertical approach axis
        (the redundant case) come out invalid."""
        p = np.atleast_2d(np.asarray(position, dtype=float))
        r = np.asarray(rotation, dtype=float).reshape(-1, 3, 3)
        n = len(p)
        with np.errstate(invalid="ignore", divide="ignore"):
            qt, _, geo, _ = self._wrist_branches(p, r, np.arange(n))
        limits_ok, carriage_ok = self._masks(qt)
        valid = geo & limits_ok & carriage_ok & ~np.isnan(qt).any(axis=0)
        return qt.T.reshape(n, 4, 6), valid.reshape(n, 4)

    # The two solvers return candidates (joints, pose_index, geometric_ok, extra_limit_hits).

    def _wrist_branches(self, p, r, pose_idx):
        """The four discrete solutions of regular full poses, as (6, N * 4): per pose the
        joint-3 branch (t = +1, -1) times the elbow (sign of cos joint1)."""
        m = self.model
        n = len(p)
        ax, ay, az = r[:, 0, 2], r[:, 1, 2], r[:, 2, 2]
        horiz = np.hypot(ax, ay)
        t = np.array([1.0, -1.0])
        s3 = np.multiply.outer(horiz, t)  # (N, 2)
        c3 = -az[:, None]
        cos_phi = np.multiply.outer(ax / horiz, t)
        sin_phi = np.multiply.outer(ay / horiz, t)
        theta3 = np.arctan2(s3, c3)
        phi = np.arctan2(sin_phi, cos_phi)
        theta4 = _roll(cos_phi, sin_phi, c3, s3, r[:, None, :, 0])
        rho = m.d3_m + m.d4_m * s3
        u = (p[:, 1:2] - rho * sin_phi - m.e4_m) / m.d2_m
        reach_ok = np.abs(u) <= 1.0 + EDGE_TOL
        np.clip(u, -1.0, 1.0, out=u)
        cos1 = np.sqrt(1.0 - u * u)
        # The split depends on the wrist branch only (C_z), not on the elbow.
        lift = p[:, 2:3] + m.d4_m * c3 - m.h_m - m.e1_m
        ok = reach_ok & (lift > 0) & (lift <= m.d1_m + EDGE_TOL)
        half_span = m.e2_m / 2 + np.sqrt(np.maximum(m.d1_m**2 - lift * lift, 0.0))
        mid0 = p[:, 0:1] - rho * cos_phi - m.e3_m  # C_x - e3 without the d2 term
        qt = np.empty((6, n, 2, 2))
        for k, elbow in enumerate((1.0, -1.0)):
            theta1 = np.arctan2(u, elbow * cos1)
            mid = mid0 - (elbow * m.d2_m) * cos1
            qt[0, :, :, k] = mid - half_span
            qt[1, :, :, k] = mid + half_span
            qt[2, :, :, k] = theta1
            qt[3, :, :, k] = wrap_once(phi - theta1)
            qt[4, :, :, k] = theta3
            qt[5, :, :, k] = theta4
        ok4 = np.repeat(ok.reshape(-1), 2)
        return qt.reshape(6, -1), np.repeat(pose_idx, 4), ok4, np.zeros(0, dtype=int)

    def _grid(self, p, c3, s3, step):
        """The slider1 grid of each row of `_family`: where it lies and how many points
        (`counts`); cheap, so a request's work is known before any candidate is made."""
        m = self.model
        rho = m.d3_m + m.d4_m * s3
        vert = p[:, 2] + m.d4_m * c3 - m.h_m - m.e1_m
        lift_ok = (vert > 0) & (vert <= m.d1_m + EDGE_TOL)
        half = np.sqrt(np.maximum(m.d1_m**2 - vert**2, 0.0))
        dy = p[:, 1] - m.e4_m
        w2 = (m.d2_m + np.abs(rho)) ** 2 - dy**2
        geo_ok = lift_ok & (w2 >= 0)
        w = np.sqrt(np.maximum(w2, 0.0))
        offset = m.e3_m + m.e2_m / 2 + half  # C_x - slider1
        lo = p[:, 0] - w - offset
        hi = p[:, 0] + w - offset
        lim1, lim2 = self.model.joints["slider1"], self.model.joints["slider2"]
        lo_lim = np.maximum(
            lo, np.maximum(lim1.min_position, lim2.min_position - m.e2_m - 2 * half)
        )
        hi_lim = np.minimum(
            hi, np.minimum(lim1.max_position, lim2.max_position - m.e2_m - 2 * half)
        )
        k_lo = np.ceil(lo_lim / step - 1e-9)
        k_hi = np.floor(hi_lim / step + 1e-9)
        counts = np.where(geo_ok, np.maximum(k_hi - k_lo + 1, 0), 0).astype(np.int64)
        return rho, half, dy, offset, geo_ok, lo, hi, k_lo, counts

    def candidate_counts(self, position, full, orientation, pitch, step) -> np.ndarray:
        """How many candidates the solvers will make per pose (N,), without making them:
        4 for a regular full pose; for the paper's mode and a vertical approach axis, 2 elbows
        per point of each joint-3 branch's slider1 grid. Orientations are unit quaternions."""
        p = np.atleast_2d(np.asarray(position, dtype=float))
        n = len(p)
        step = np.broadcast_to(np.asarray(step, dtype=float), (n,))
        out = np.where(full, 4, 0).astype(np.int64)
        with np.errstate(invalid="ignore"):
            q = np.asarray(orientation, dtype=float).reshape(n, 4)
            az = 1 - 2 * (q[:, 0] ** 2 + q[:, 1] ** 2)  # the approach axis' z
            horiz = np.sqrt(np.maximum(1 - az * az, 0.0))
        sing = np.flatnonzero(full & (horiz < SINGULAR_SIN3))
        if len(sing):
            c3 = np.sign(-az[sing])
            out[sing] = 2 * self._grid(p[sing], c3, np.zeros(len(sing)), step[sing])[-1]
        paper = np.flatnonzero(~np.asarray(full))
        if len(paper):
            c3, s3 = -np.sin(pitch[paper]), np.cos(pitch[paper])
            counts = self._grid(p[paper], c3, s3, step[paper])[-1]
            counts += np.where(
                s3 > SINGULAR_SIN3, self._grid(p[paper], c3, -s3, step[paper])[-1], 0
            )
            out[paper] = 2 * counts
        return out

    def _family(self, p, c3, s3, r_target, yaw_free, delta, step, pose_idx):
        """Solutions along the slider1 grid for rows of (P, theta3 branch, orientation target).

        yaw_free: the target is Rz(psi) r_target with psi = phi + delta (the paper's mode);
        otherwise r_target is the orientation itself (the redundant full pose).
        """
        m = self.model
        theta3 = np.arctan2(s3, c3)
        rho, half, dy, offset, geo_ok, lo, hi, k_lo, counts = self._grid(p, c3, s3, step)
        limited_out = pose_idx[geo_ok & (counts == 0) & (hi >= lo)]

        row = np.repeat(np.arange(len(p)), counts)
        starts = np.cumsum(counts) - counts
        k = k_lo[row] + (np.arange(len(row)) - starts[row])
        s1 = k * step[row]
        rho_r, half_r = rho[row], half[row]
        dx = p[row, 0] - (s1 + offset[row])
        dy_r = dy[row]
        c2 = (dx * dx + dy_r * dy_r - m.d2_m**2 - rho_r**2) / (2 * m.d2_m * rho_r)
        ok = np.abs(c2) <= 1.0 + EDGE_TOL
        c2 = np.clip(c2, -1.0, 1.0)
        s2 = s1 + m.e2_m + 2 * half_r
        theta3_r = theta3[row]
        if yaw_free:
            # The target turns with phi (psi = phi + delta), so joint4 is constant along a row.
            x_tool = np.einsum("nij,nj->ni", rot_z(delta), r_target[:, :, 0])
            theta4_row = _roll(1.0, 0.0, c3, s3, x_tool)
        cand, owners, oks = [], [], []
        for elbow in (1.0, -1.0):
            sin2 = elbow * np.sqrt(1.0 - c2 * c2)
            theta2 = np.arctan2(sin2, c2)
            theta1 = wrap_once(np.arctan2(dy_r, dx) - np.arctan2(rho_r * sin2, m.d2_m + rho_r * c2))
            phi = theta1 + theta2
            if yaw_free:
                theta4 = theta4_row[row]
            else:
                theta4 = _roll(np.cos(phi), np.sin(phi), c3[row], s3[row], r_target[row, :, 0])
            cand.append(np.stack([s1, s2, theta1, theta2, theta3_r, theta4]))
            owners.append(pose_idx[row])
            oks.append(ok)
        return (
            np.concatenate(cand, axis=1),
            np.concatenate(owners),
            np.concatenate(oks),
            limited_out,
        )

    def _finish(self, parts, n, seed, max_solutions) -> IKResult:
        """Filter candidates by the constraints, sort by seed distance, cap per pose, explain.

        Candidates arrive joint-major (6, M) so every pass over them is contiguous.
        """
        if len(parts) == 1:
            qt, owner, geo, limited_out = parts[0]
        else:
            qt, owner, geo, limited_out = (
                np.concatenate([c[0] for c in parts], axis=1),
                *(np.concatenate([c[k] for c in parts]) for k in (1, 2, 3)),
            )
        limits_ok, carriage_ok = self._masks(qt)
        limits_ok &= geo
        valid = limits_ok & carriage_ok

        codes = reason_codes(owner, geo, limits_ok, valid, limited_out, n)
        qt, owner = qt[:, valid], owner[valid]
        for row, lo, hi in zip(qt, self.lower, self.upper):  # the EDGE_TOL slack, clipped away
            np.clip(row, lo, hi, out=row)
        qt, owner = ranked(qt, owner, n, seed, max_solutions)
        return IKResult(joints=qt.T, pose_index=owner, reason_codes=codes)

    # ------------------------------------------------------------------ differential
    def jacobian(self, joints: np.ndarray) -> np.ndarray:
        """Geometric Jacobian (N, 6, 6) of the tool (hybrid_arm/kinematics/differential.py)."""
        return differential.jacobian(self, joints)

    def manipulability(self, joints: np.ndarray) -> np.ndarray:
        """Yoshikawa's measure |det J| (N,); 0 at a singularity (differential.py)."""
        return differential.manipulability(self, joints)
