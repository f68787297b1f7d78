"""Batched quaternion and rotation helpers on numpy arrays; quaternions are (w, x, y, z)."""

from __future__ import annotations

import numpy as np


def normalize(q: np.ndarray) -> np.ndarray:
    """Scale quaternions to unit norm."""
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


_CONJ = np.array([1.0, -1.0, -1.0, -1.0])


def conj(q: np.ndarray) -> np.ndarray:
    """Return the conjugate (the inverse of a unit quaternion)."""
    return q * _CONJ


# Row r of the Hamilton product a * b is a[_MUL_INDEX[r]] * _MUL_SIGN[r] dotted with b: building
# that left-multiplication matrix and one matmul is several times faster than 16 products.
_MUL_INDEX = np.array([[0, 1, 2, 3], [1, 0, 3, 2], [2, 3, 0, 1], [3, 2, 1, 0]])
_MUL_SIGN = np.array(
    [[1.0, -1.0, -1.0, -1.0], [1.0, 1.0, -1.0, 1.0], [1.0, 1.0, 1.0, -1.0], [1.0, -1.0, 1.0, 1.0]]
)


_CONJ_MUL_SIGN = _MUL_SIGN * _CONJ[_MUL_INDEX]  # the same matrix built from conj(a)


def mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Return the Hamilton product a * b (leading axes broadcast)."""
    return ((np.asarray(a)[..., _MUL_INDEX] * _MUL_SIGN) @ np.asarray(b)[..., None])[..., 0]


def conj_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Return conj(a) * b, a's inverse times b for unit quaternions, in one product."""
    return ((np.asarray(a)[..., _MUL_INDEX] * _CONJ_MUL_SIGN) @ np.asarray(b)[..., None])[..., 0]


def rotate_frame(q: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """Express quaternions given in one frame in another: the vector part is rotated."""
    return np.concatenate([q[..., :1], q[..., 1:] @ rotation.T], axis=-1)


def to_matrix(q: np.ndarray) -> np.ndarray:
    """Convert unit quaternions [..., 4] to rotation matrices [..., 3, 3]."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - w * z),
            2 * (x * z + w * y),
            2 * (x * y + w * z),
            1 - 2 * (x * x + z * z),
            2 * (y * z - w * x),
            2 * (x * z - w * y),
            2 * (y * z + w * x),
            1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    ).reshape(q.shape[:-1] + (3, 3))


def from_axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Build quaternions rotating by ``angle`` about unit ``axis`` (broadcast together)."""
    half = 0.5 * np.asarray(angle)[..., None]
    return np.concatenate([np.cos(half), np.sin(half) * axis], axis=-1)


def angle(q: np.ndarray) -> np.ndarray:
    """Return the rotation angle in [0, pi] of unit quaternions (the axis-angle magnitude)."""
    vector = np.linalg.norm(q[..., 1:], axis=-1)
    return 2.0 * np.arctan2(vector, np.abs(q[..., 0]))


def slerp(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Interpolate unit quaternions along the shorter arc; ``t`` in [0, 1] broadcasts."""
    t = np.asarray(t)[..., None]
    dot = np.sum(a * b, axis=-1, keepdims=True)
    b = np.where(dot < 0.0, -b, b)  # q and -q are the same rotation: take the short way
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_theta = np.sin(theta)
    near = sin_theta < 1e-8
    safe = np.where(near, 1.0, sin_theta)
    wa = np.where(near, 1.0 - t, np.sin((1.0 - t) * theta) / safe)
    wb = np.where(near, t, np.sin(t * theta) / safe)
    return normalize(wa * a + wb * b)


def yaw(q: np.ndarray) -> np.ndarray:
    """Return the heading angle about +Z of the body's +X axis."""
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def decompose(rotations: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """Decompose rotations [N, 3, 3] into angles about three orthogonal axes, in chain order.

    Solves R = R_a1(t1) R_a2(t2) R_a3(t3) for signed coordinate axes a1, a2, a3: in the basis
    B = [a1 a2 a3] (a3 negated if B is improper) the problem is the XYZ Tait-Bryan case.
    """
    basis = np.stack(axes, axis=1).astype(float)
    sign3 = 1.0
    if np.linalg.det(basis) < 0:  # keep B a proper rotation; flip the third angle instead
        basis[:, 2] *= -1.0
        sign3 = -1.0
    local = basis.T @ rotations @ basis  # R' = Rx(a) Ry(b) Rz(c)
    a = np.arctan2(-local[:, 1, 2], local[:, 2, 2])
    b = np.arctan2(local[:, 0, 2], np.hypot(local[:, 0, 0], local[:, 0, 1]))
    c = np.arctan2(-local[:, 0, 1], local[:, 0, 0])
    return np.stack([a, b, sign3 * c], axis=-1)


def compose(axes: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Compose hinge rotations about ``axes`` [K, 3] with ``angles`` [N, K] into quaternions."""
    q = from_axis_angle(axes[0], angles[:, 0])
    for k in range(1, len(axes)):
        q = mul(q, from_axis_angle(axes[k], angles[:, k]))
    return q


def to_rotvec(q: np.ndarray) -> np.ndarray:
    """Convert unit quaternions to rotation vectors (axis times angle, angle in [0, pi])."""
    w, vector = q[..., 0], q[..., 1:]
    sin_half = np.sqrt(np.einsum("...i,...i->...", vector, vector))
    # angle / sin(angle / 2) with w >= 0 (q and -q are one rotation: the short angle); the
    # floor keeps 0 / 0 away, and below it the vector is too small for the scale to matter.
    scale = 2.0 * np.arctan2(sin_half, np.abs(w)) / np.maximum(sin_half, 1e-12)
    return vector * np.copysign(scale, w)[..., None]


def from_yaw(yaw_angle: np.ndarray) -> np.ndarray:
    """Build quaternions rotating by ``yaw_angle`` about +Z."""
    half = 0.5 * np.asarray(yaw_angle)
    zeros = np.zeros_like(half)
    return np.stack([np.cos(half), zeros, zeros, np.sin(half)], axis=-1)


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors [..., 3] by unit quaternions [..., 4]: v + 2w (u x v) + 2 u x (u x v)."""
    w, u = q[..., :1], q[..., 1:]
    uv = _cross(u, v)
    return v + 2.0 * (w * uv + _cross(u, uv))


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Return a x b over the last axis (np.cross is several times slower on small batches)."""
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx], axis=-1)


def up_axis(q: np.ndarray) -> np.ndarray:
    """Return the body's +Z axis in the world for unit quaternions [..., 4]."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], axis=-1)
