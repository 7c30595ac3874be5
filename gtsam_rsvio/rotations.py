"""Rotation matrix <-> Hamilton quaternion, vectorized; the one conversion of the package.

Quaternions are Hamilton, ordered ``w, x, y, z`` here (gtsam, EuRoC). Formats that store
``x, y, z, w`` (TUM files, scipy, ZJU) reorder at their boundary (``conventions.md``).
"""

from __future__ import annotations

import numpy as np


def rot_to_quat_wxyz(R: np.ndarray) -> np.ndarray:
    """(N,3,3) rotations -> (N,4) Hamilton quaternions w, x, y, z with w >= 0.

    Shepperd's method: per rotation, take the largest of ``4 w^2 = 1 + tr R`` and
    ``4 x^2 = 1 + 2 R_xx - tr R`` (likewise y, z) for the division, which keeps it well conditioned.
    """
    R = np.asarray(R, dtype=float).reshape(-1, 3, 3)
    tr = np.trace(R, axis1=1, axis2=2)
    cand = np.column_stack([1.0 + tr, 1.0 + 2 * R[:, 0, 0] - tr, 1.0 + 2 * R[:, 1, 1] - tr, 1.0 + 2 * R[:, 2, 2] - tr])
    j = np.argmax(cand, axis=1)
    q = np.empty((R.shape[0], 4))
    s = 2.0 * np.sqrt(np.maximum(cand[np.arange(len(j)), j], 1e-300))   # = 4 |q_j|
    d21, d02, d10 = R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]
    s01, s02, s12 = R[:, 0, 1] + R[:, 1, 0], R[:, 0, 2] + R[:, 2, 0], R[:, 1, 2] + R[:, 2, 1]
    rows = [np.column_stack([s / 4, d21 / s, d02 / s, d10 / s]),
            np.column_stack([d21 / s, s / 4, s01 / s, s02 / s]),
            np.column_stack([d02 / s, s01 / s, s / 4, s12 / s]),
            np.column_stack([d10 / s, s02 / s, s12 / s, s / 4])]
    for k in range(4):
        q[j == k] = rows[k][j == k]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q * np.where(q[:, :1] < 0, -1.0, 1.0)


def quat_wxyz_to_rot(q_wxyz: np.ndarray) -> np.ndarray:
    """(N,4) unit quaternions w, x, y, z -> (N,3,3) rotation matrices (normalized first)."""
    q = np.asarray(q_wxyz, dtype=float).reshape(-1, 4)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    R = np.empty((q.shape[0], 3, 3))
    R[:, 0, 0] = 1 - 2 * (y * y + z * z)
    R[:, 0, 1] = 2 * (x * y - z * w)
    R[:, 0, 2] = 2 * (x * z + y * w)
    R[:, 1, 0] = 2 * (x * y + z * w)
    R[:, 1, 1] = 1 - 2 * (x * x + z * z)
    R[:, 1, 2] = 2 * (y * z - x * w)
    R[:, 2, 0] = 2 * (x * z - y * w)
    R[:, 2, 1] = 2 * (y * z + x * w)
    R[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return R
