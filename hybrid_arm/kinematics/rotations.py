"""Rotation helpers, vectorized over a leading batch axis. Quaternions are [x, y, z, w]."""

from __future__ import annotations

import numpy as np


def rot_z(angle: np.ndarray | float) -> np.ndarray:
    """Rotations about z, shape (..., 3, 3)."""
    c, s = np.cos(angle), np.sin(angle)
    out = np.zeros(np.shape(angle) + (3, 3))
    out[..., 0, 0], out[..., 0, 1] = c, -s
    out[..., 1, 0], out[..., 1, 1] = s, c
    out[..., 2, 2] = 1.0
    return out


def rot_x(angle: np.ndarray | float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    out = np.zeros(np.shape(angle) + (3, 3))
    out[..., 0, 0] = 1.0
    out[..., 1, 1], out[..., 1, 2] = c, -s
    out[..., 2, 1], out[..., 2, 2] = s, c
    return out


def rot_y(angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    out = np.zeros(np.shape(angle) + (3, 3))
    out[..., 0, 0], out[..., 0, 2] = c, s
    out[..., 1, 1] = 1.0
    out[..., 2, 0], out[..., 2, 2] = -s, c
    return out


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) [x, y, z, w] -> rotation matrices (..., 3, 3)."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = np.moveaxis(q, -1, 0)
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - z * w)
    out[..., 0, 2] = 2 * (x * z + y * w)
    out[..., 1, 0] = 2 * (x * y + z * w)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - x * w)
    out[..., 2, 0] = 2 * (x * z - y * w)
    out[..., 2, 1] = 2 * (y * z + x * w)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def matrix_to_quat(m: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> unit quaternions (..., 4) [x, y, z, w], w >= 0.

    Picks the numerically largest of the four candidate forms per matrix (Shepperd's method),
    so it stays exact near 180-degree rotations.
    """
    m = np.asarray(m, dtype=float)
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    trace = m00 + m11 + m22
    cand = np.stack([trace, m00, m11, m22], axis=-1)
    pick = np.argmax(cand, axis=-1)
    q = np.empty(m.shape[:-2] + (4,))
    # w largest
    s = np.sqrt(np.maximum(1.0 + trace, 0.0)) * 2
    qw = np.stack(
        [
            (m[..., 2, 1] - m[..., 1, 2]) / np.where(s == 0, 1, s),
            (m[..., 0, 2] - m[..., 2, 0]) / np.where(s == 0, 1, s),
            (m[..., 1, 0] - m[..., 0, 1]) / np.where(s == 0, 1, s),
            s / 4,
        ],
        axis=-1,
    )
    s = np.sqrt(np.maximum(1.0 + m00 - m11 - m22, 0.0)) * 2
    s_ = np.where(s == 0, 1, s)
    qx = np.stack(
        [
            s / 4,
            (m[..., 0, 1] + m[..., 1, 0]) / s_,
            (m[..., 0, 2] + m[..., 2, 0]) / s_,
            (m[..., 2, 1] - m[..., 1, 2]) / s_,
        ],
        axis=-1,
    )
    s = np.sqrt(np.maximum(1.0 - m00 + m11 - m22, 0.0)) * 2
    s_ = np.where(s == 0, 1, s)
    qy = np.stack(
        [
            (m[..., 0, 1] + m[..., 1, 0]) / s_,
            s / 4,
            (m[..., 1, 2] + m[..., 2, 1]) / s_,
            (m[..., 0, 2] - m[..., 2, 0]) / s_,
        ],
        axis=-1,
    )
    s = np.sqrt(np.maximum(1.0 - m00 - m11 + m22, 0.0)) * 2
    s_ = np.where(s == 0, 1, s)
    qz = np.stack(
        [
            (m[..., 0, 2] + m[..., 2, 0]) / s_,
            (m[..., 1, 2] + m[..., 2, 1]) / s_,
            s / 4,
            (m[..., 1, 0] - m[..., 0, 1]) / s_,
        ],
        axis=-1,
    )
    q = np.choose(pick[..., None], [qw, qx, qy, qz])
    q = q * np.where(q[..., 3:4] < 0, -1.0, 1.0)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def rpy_to_matrix(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Fixed-axis roll (x), pitch (y), yaw (z) in frame A: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    return rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)


def matrix_to_rpy(m: np.ndarray) -> np.ndarray:
    """Inverse of rpy_to_matrix: (..., 3) [roll, pitch, yaw]."""
    m = np.asarray(m, dtype=float)
    pitch = np.arctan2(-m[..., 2, 0], np.hypot(m[..., 0, 0], m[..., 1, 0]))
    roll = np.arctan2(m[..., 2, 1], m[..., 2, 2])
    yaw = np.arctan2(m[..., 1, 0], m[..., 0, 0])
    return np.stack([roll, pitch, yaw], axis=-1)


def rotation_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle (rad) of the rotation taking a to b; exact for small angles."""
    diff = np.linalg.norm(np.asarray(a) - np.asarray(b), axis=(-2, -1))
    return 2.0 * np.arcsin(np.clip(diff / (2.0 * np.sqrt(2.0)), 0.0, 1.0))


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles wrapped into (-pi, pi]."""
    w = np.remainder(np.asarray(a) + np.pi, 2 * np.pi) - np.pi
    return np.where(w == -np.pi, np.pi, w)


def dh_link(alpha: float, a: float, theta: np.ndarray, d: float) -> np.ndarray:
    """Modified-DH link transforms Rx(alpha) Tx(a) Rz(theta) Tz(d), shape (N, 4, 4)."""
    ct, st = np.cos(theta), np.sin(theta)
    ca, sa = np.cos(alpha), np.sin(alpha)
    t = np.zeros(theta.shape + (4, 4))
    t[:, 0, 0], t[:, 0, 1], t[:, 0, 3] = ct, -st, a
    t[:, 1, 0], t[:, 1, 1], t[:, 1, 2], t[:, 1, 3] = st * ca, ct * ca, -sa, -sa * d
    t[:, 2, 0], t[:, 2, 1], t[:, 2, 2], t[:, 2, 3] = st * sa, ct * sa, ca, ca * d
    t[:, 3, 3] = 1.0
    return t


def wrap_once(a: np.ndarray) -> np.ndarray:
    """Wrap a difference of two angles in (-pi, pi], which lies in (-2 pi, 2 pi], into (-pi, pi]."""
    return a - (2 * np.pi) * (a > np.pi) + (2 * np.pi) * (a <= -np.pi)
