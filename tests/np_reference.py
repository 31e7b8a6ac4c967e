"""float64 NumPy quaternion references shared by the tests, written from SPEC §1 (``(w, x, y,
z)``, Hamilton product, ``rotate(q, v) = q v q*``), independent of ``wavejax.math``."""

from __future__ import annotations

import numpy as np


def np_qmul(a, b):
    """Hamilton product ``a ⊗ b`` of two ``(w, x, y, z)`` quaternions."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def np_rotate(q, v):
    """``q v q*`` for a unit quaternion ``q`` and a 3-vector ``v``."""
    w, u = q[0], np.asarray(q[1:], np.float64)
    v = np.asarray(v, np.float64)
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)
