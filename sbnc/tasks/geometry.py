"""Rotation helpers shared by the tasks: quaternions (w, x, y, z), MuJoCo's convention."""

from __future__ import annotations

import jax
import jax.numpy as jnp

Array = jax.Array


def quat_mul(a: Array, b: Array) -> Array:
    """Hamilton product a ⊗ b of quaternions stored as (w, x, y, z), batched on leading axes."""
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return jnp.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conj(q: Array) -> Array:
    """Conjugate of a quaternion (the inverse of a unit quaternion)."""
    return q * jnp.array([1.0, -1.0, -1.0, -1.0], dtype=q.dtype)


def quat_to_mat(q: Array) -> Array:
    """Rotation matrix (3, 3) of one unit quaternion (w, x, y, z)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return jnp.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_to_rotvec(q: Array) -> Array:
    """Rotation vector (axis times angle, angle in [0, pi]) of a unit quaternion.

    q and -q give the same vector: the sign is fixed by making the scalar part non-negative,
    so a body that has turned by 2*pi is not mistaken for one that is maximally wrong.
    """
    q = jnp.where(q[..., :1] < 0.0, -q, q)
    w, v = q[..., 0], q[..., 1:]
    s2 = jnp.sum(jnp.square(v), axis=-1)
    small = s2 < 1e-14
    # angle / sin(angle / 2) tends to 2 / w as the rotation vanishes. Branch (and keep the unused
    # branch away from 0, since jnp.where differentiates both) so that neither the value nor
    # its gradient is NaN at the goal.
    s = jnp.sqrt(jnp.where(small, 1.0, s2))
    scale = jnp.where(small, 2.0 / jnp.maximum(w, 1e-7), 2.0 * jnp.arctan2(s, w) / s)
    return scale[..., None] * v


def yaw_quat(angle: Array | float) -> Array:
    """Quaternion of a rotation by ``angle`` (rad) about the world vertical axis."""
    half = 0.5 * jnp.asarray(angle, jnp.float32)
    zero = jnp.zeros_like(half)
    return jnp.stack([jnp.cos(half), zero, zero, jnp.sin(half)], axis=-1)


def rotate(axis: Array, angle: Array, v: Array) -> Array:
    """Rotate ``v`` by ``angle`` about the unit ``axis`` (Rodrigues' formula)."""
    c, s = jnp.cos(angle), jnp.sin(angle)
    return v * c + jnp.cross(axis, v) * s + axis * jnp.dot(axis, v) * (1.0 - c)
