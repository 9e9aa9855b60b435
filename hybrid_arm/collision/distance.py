"""Signed distances between capsules and obstacles, vectorized: pure numpy, no I/O.

Layout: coordinates first. A point array is (3, ...) (x, y, z, each an array over any leading
shape that broadcasts), a rotation (3, 3, ...): contiguous elementwise passes, no small axes.

A capsule is a segment [p0, p1] and a radius r; its distance to a convex obstacle is the
segment's minus r (a capsule is the segment grown by a ball). Negative values are penetration.
How exact each one is:

* segment-segment: closed form (Ericson's clamped solution): exact to rounding, and so is the
  penetration of two capsules (r1 + r2 - the core distance; when the cores cross it is r1 + r2,
  the way out perpendicular to both).
* segment-halfspace: the nearer end point: exact, penetration too.
* segment-box: the squared distance along the segment is convex and piecewise quadratic with
  at most six breaks (where a coordinate crosses a face). The slope's sign at the breaks brackets
  the one piece that holds the minimum, solved in closed form: exact to rounding. Penetration
  (the core meets the box) by the separating axes of a segment and a box (the three face normals
  and the segment's direction crossed with each edge): the exact minimal translation.
* segment-cylinder: no closed form (a quartic); the squared distance is convex and C1, so
  bisection on its slope (BISECTION_STEPS halvings of [0, 1]: the parameter to 6e-14, the
  distance to rounding: it is flat at its minimum). When the core enters the cylinder, the
  value is -(the depth of the core's deepest point): that point must move at least so far, a
  lower bound of the penetration.
"""

from __future__ import annotations

import numpy as np

BISECTION_STEPS = 44  # [0, 1] halved to 6e-14 for the cylinder
GOLDEN_STEPS = 60  # golden-section steps for the depth inside a cylinder (0.618^60 ~ 3e-13)


def dot(x, y) -> np.ndarray:
    return x[0] * y[0] + x[1] * y[1] + x[2] * y[2]


def segment_segment(p0, p1, q0, q1) -> np.ndarray:
    """Distance between segments [p0, p1] and [q0, q1] (each (3, ...), broadcast)."""
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a, e, f = dot(d1, d1), dot(d2, d2), dot(d2, r)
    c, b = dot(d1, r), dot(d1, d2)
    tiny = 1e-300
    a_safe, e_safe = np.where(a > tiny, a, 1.0), np.where(e > tiny, e, 1.0)
    denom = a * e - b * b
    s = np.where(
        denom > 0, np.clip((b * f - c * e) / np.where(denom > 0, denom, 1.0), 0.0, 1.0), 0.0
    )
    t = np.where(e > tiny, (b * s + f) / e_safe, 0.0)
    s_lo = np.where(a > tiny, np.clip(-c / a_safe, 0.0, 1.0), 0.0)
    s_hi = np.where(a > tiny, np.clip((b - c) / a_safe, 0.0, 1.0), 0.0)
    s = np.where(
        (t < 0) | (e <= tiny), s_lo, np.where(t > 1, s_hi, s)
    )  # e = 0: q is a point, t = 0
    t = np.clip(t, 0.0, 1.0)
    gap = p0 + s * d1 - q0 - t * d2
    return np.sqrt(dot(gap, gap))


def segment_halfspace(p0, p1, point, normal) -> np.ndarray:
    """Signed distance from a segment to the solid {x : (x - point) . normal <= 0}."""
    return np.minimum(dot(p0 - point, normal), dot(p1 - point, normal))


def _to_frame(rotation, v):
    """R^T v for rotation (3, 3, ...) and v (3, ...)."""
    return np.stack(
        [rotation[0, i] * v[0] + rotation[1, i] * v[1] + rotation[2, i] * v[2] for i in range(3)]
    )


def segment_box(p0, p1, center, rotation, half) -> np.ndarray:
    """Signed distance from a segment to a box (centre, rotation of its axes (3, 3, ...), half
    extents (3, ...)); negative: the exact penetration depth of the segment."""
    u0 = _to_frame(rotation, p0 - center)
    d = _to_frame(rotation, p1 - p0)
    u0, d = np.broadcast_arrays(u0, d)
    half = np.broadcast_to(half, u0.shape)

    def slope(t):  # half the derivative of the squared distance at t
        x = u0 + t * d
        return dot(d, np.where(x > half, x - half, np.where(x < -half, x + half, 0.0)))

    lo, hi = np.zeros(u0.shape[1:]), np.ones(u0.shape[1:])
    s_lo, s_hi = slope(lo), slope(hi)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for sign in (1.0, -1.0):
            for i in range(3):
                k = (sign * half[i] - u0[i]) / d[i]
                k = np.where((k > 0) & (k < 1), k, np.nan)
                s_k = slope(np.nan_to_num(k))
                lo = np.where(~np.isnan(k) & (s_k <= 0) & (k > lo), k, lo)
                hi = np.where(~np.isnan(k) & (s_k >= 0) & (k < hi), k, hi)
    # [lo, hi] holds no break inside: one quadratic piece (its faces from the midpoint).
    x_mid = u0 + (lo + hi) / 2 * d
    side = np.where(x_mid > half, 1.0, np.where(x_mid < -half, -1.0, 0.0))
    active = side != 0
    quad = np.sum(np.where(active, d * d, 0.0), axis=0)
    lin = np.sum(np.where(active, d * (u0 - side * half), 0.0), axis=0)
    t = np.where(
        s_lo >= 0,
        0.0,
        np.where(s_hi <= 0, 1.0, np.where(quad > 0, -lin / np.where(quad > 0, quad, 1.0), lo)),
    )
    t = np.clip(t, lo, hi)
    out = np.maximum(np.abs(u0 + t * d) - half, 0.0)
    result = np.sqrt(dot(out, out))
    meets = _segment_meets_box(u0, d, half)
    if np.any(meets):
        result = np.where(meets, -_segment_box_depth(u0, d, half), result)
    return result


def _segment_meets_box(u0, d, half) -> np.ndarray:
    """Whether the segment meets the box (slab clipping, the box's frame): decided apart from
    the distance, whose minimum on a crossing segment may round to a face's 1e-17."""
    enter, leave = np.zeros(u0.shape[1:]), np.ones(u0.shape[1:])
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for i in range(3):
            t1, t2 = (-half[i] - u0[i]) / d[i], (half[i] - u0[i]) / d[i]
            flat = d[i] == 0
            inside = np.abs(u0[i]) <= half[i]
            enter = np.maximum(
                enter, np.where(flat, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2))
            )
            leave = np.minimum(
                leave, np.where(flat, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2))
            )
    return enter <= leave


def _segment_box_depth(u0, d, half) -> np.ndarray:
    """The minimal translation that takes a segment out of a box it meets (box frame): the
    least overlap over the separating axes of the pair."""
    best = None
    for i in range(3):  # the face normals
        h = half[i]
        s0, s1 = u0[i], u0[i] + d[i]
        overlap = np.minimum(h - np.minimum(s0, s1), h + np.maximum(s0, s1))
        best = overlap if best is None else np.minimum(best, overlap)
    scale = np.sqrt(dot(d, d))
    for i in range(3):  # d x e_i: zero at i, (d[i+2], -d[i+1]) at i+1, i+2
        axis = [None, None, None]
        axis[i] = np.zeros_like(d[i])
        axis[(i + 1) % 3], axis[(i + 2) % 3] = d[(i + 2) % 3], -d[(i + 1) % 3]
        norm = np.sqrt(axis[0] ** 2 + axis[1] ** 2 + axis[2] ** 2)
        ok = norm > 1e-12 * np.maximum(scale, 1e-300)
        axis = [a / np.where(ok, norm, 1.0) for a in axis]
        h = np.abs(axis[0]) * half[0] + np.abs(axis[1]) * half[1] + np.abs(axis[2]) * half[2]
        s0 = dot(axis, u0)
        s1 = s0 + dot(axis, d)
        overlap = np.minimum(h - np.minimum(s0, s1), h + np.maximum(s0, s1))
        best = np.where(ok, np.minimum(best, overlap), best)
    return best


def segment_cylinder(p0, p1, center, axis, radius, half_length) -> np.ndarray:
    """Signed distance from a segment to a solid cylinder (unit axis (3, ...)); see the
    module's note on the negative values."""
    rel, d = p0 - center, p1 - p0
    z0, zd = dot(rel, axis), dot(d, axis)
    q0, qd = rel - z0 * axis, d - zd * axis
    z0, zd, radius, half_length = np.broadcast_arrays(z0, zd, radius, half_length)
    q0, qd = np.broadcast_to(q0, (3,) + z0.shape), np.broadcast_to(qd, (3,) + z0.shape)
    qq, qqd, qdqd = dot(q0, q0), dot(q0, qd), dot(qd, qd)

    def parts(t):
        rho = np.sqrt(np.maximum(qq + 2 * t * qqd + t * t * qdqd, 0.0))
        z = z0 + t * zd
        return z, rho, np.maximum(np.abs(z) - half_length, 0.0), np.maximum(rho - radius, 0.0)

    def rising(t):
        """Whether the squared distance grows at t (dr = 0 wherever rho = 0, so no where())."""
        z, rho, dz, dr = parts(t)
        return dz * np.sign(z) * zd + dr * (qqd + t * qdqd) / np.maximum(rho, 1e-300) > 0

    lo, width = np.zeros(z0.shape), 1.0
    for _ in range(BISECTION_STEPS):  # lo + width brackets the minimum from above
        width /= 2
        lo = lo + width * ~rising(lo + width)
    t = lo
    _, _, dz, dr = parts(t)
    result = np.sqrt(dz * dz + dr * dr)
    inside = result <= 1e-12
    if np.any(inside):
        result = np.where(
            inside, -_cylinder_depth(z0, zd, qq, qqd, qdqd, radius, half_length, inside), result
        )
    return result


def _cylinder_depth(z0, zd, qq, qqd, qdqd, radius, half_length, rows) -> np.ndarray:
    """The depth of a segment's deepest point inside a cylinder, at `rows` (0 elsewhere): the
    maximum over t of min(half_length - |z|, radius - rho), a concave function (golden section)."""
    z0, zd, qq, qqd, qdqd, radius, half_length = (
        v[rows] for v in (z0, zd, qq, qqd, qdqd, radius, half_length)
    )

    def depth(t):
        rho = np.sqrt(np.maximum(qq + 2 * t * qqd + t * t * qdqd, 0.0))
        return np.minimum(half_length - np.abs(z0 + t * zd), radius - rho)

    ratio = (np.sqrt(5.0) - 1) / 2
    lo, hi = np.zeros(z0.shape), np.ones(z0.shape)
    x1, x2 = hi - ratio * (hi - lo), lo + ratio * (hi - lo)
    f1, f2 = depth(x1), depth(x2)
    for _ in range(GOLDEN_STEPS):
        right = f1 < f2  # the maximum lies right of x1
        lo, hi = np.where(right, x1, lo), np.where(right, hi, x2)
        x1, x2 = (
            np.where(right, x2, hi - ratio * (hi - lo)),
            np.where(right, lo + ratio * (hi - lo), x1),
        )
        fresh = depth(np.where(right, x2, x1))
        f1, f2 = np.where(right, f2, fresh), np.where(right, fresh, f1)
    best = np.maximum(
        np.maximum(depth(np.zeros(z0.shape)), depth(np.ones(z0.shape))), np.maximum(f1, f2)
    )
    out = np.zeros(rows.shape)
    out[rows] = np.maximum(best, 0.0)
    return out
