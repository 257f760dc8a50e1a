"""Rotations and unit vectors as unconstrained parameters, for least squares."""

import jax.numpy as jnp
from jax.typing import ArrayLike
from jaxtyping import Array, Float


def rotvec_to_matrix(rotvec: Float[ArrayLike, "*batch 3"]) -> Float[Array, "*batch 3 3"]:
    """Rodrigues' formula ``R = I + sin(t) [k]x + (1 - cos(t)) [k]x^2``, exact and smooth at ``t = 0``."""
    theta2 = jnp.sum(rotvec * rotvec, axis=-1)
    small = theta2 < 1e-12
    theta2_safe = jnp.where(small, 1.0, theta2)
    theta = jnp.sqrt(theta2_safe)
    # Taylor series below 1e-6 rad keep the gradient finite at the identity.
    a = jnp.where(small, 1.0 - theta2 / 6.0, jnp.sin(theta) / theta)
    b = jnp.where(small, 0.5 - theta2 / 24.0, (1.0 - jnp.cos(theta)) / theta2_safe)
    x, y, z = rotvec[..., 0], rotvec[..., 1], rotvec[..., 2]
    zero = jnp.zeros_like(x)
    skew = jnp.stack([zero, -z, y, z, zero, -x, -y, x, zero], axis=-1).reshape(*rotvec.shape[:-1], 3, 3)
    eye = jnp.broadcast_to(jnp.eye(3), skew.shape)
    return eye + a[..., None, None] * skew + b[..., None, None] * (skew @ skew)


def matrix_to_rotvec(R: Float[ArrayLike, "*batch 3 3"]) -> Float[Array, "*batch 3"]:
    """Inverse of :func:`rotvec_to_matrix` through the unit quaternion (stable for all angles)."""
    trace = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2]
    candidates = jnp.stack(
        [
            jnp.stack([1 + trace, R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1),
            jnp.stack([R[..., 2, 1] - R[..., 1, 2], 1 + 2 * R[..., 0, 0] - trace, R[..., 0, 1] + R[..., 1, 0], R[..., 0, 2] + R[..., 2, 0]], -1),
            jnp.stack([R[..., 0, 2] - R[..., 2, 0], R[..., 0, 1] + R[..., 1, 0], 1 + 2 * R[..., 1, 1] - trace, R[..., 1, 2] + R[..., 2, 1]], -1),
            jnp.stack([R[..., 1, 0] - R[..., 0, 1], R[..., 0, 2] + R[..., 2, 0], R[..., 1, 2] + R[..., 2, 1], 1 + 2 * R[..., 2, 2] - trace], -1),
        ],
        axis=-2,
    )
    # Each row is 4 q_i q (for the i-th quaternion component); take the row
    # with the largest diagonal entry for numerical stability.
    pick = jnp.argmax(jnp.stack([1 + trace, 1 + 2 * R[..., 0, 0] - trace, 1 + 2 * R[..., 1, 1] - trace, 1 + 2 * R[..., 2, 2] - trace], -1), -1)
    q = jnp.take_along_axis(candidates, pick[..., None, None], axis=-2)[..., 0, :]
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    q = jnp.where(q[..., :1] < 0, -q, q)
    w, v = q[..., 0], q[..., 1:]
    sin_half = jnp.linalg.norm(v, axis=-1)
    angle = 2.0 * jnp.arctan2(sin_half, w)
    scale = jnp.where(sin_half > 1e-12, angle / jnp.where(sin_half > 1e-12, sin_half, 1.0), 2.0)
    return v * scale[..., None]


def tangent_basis(n: Float[ArrayLike, "3"]) -> Float[Array, "2 3"]:
    """Two unit vectors orthogonal to the unit vector ``n`` and to each other."""
    helper = jnp.where(jnp.abs(n[0]) < 0.9, jnp.array([1.0, 0.0, 0.0]), jnp.array([0.0, 1.0, 0.0]))
    e1 = jnp.cross(n, helper)
    e1 = e1 / jnp.linalg.norm(e1)
    return jnp.stack([e1, jnp.cross(n, e1)])


def perturb_unit(n0: Float[ArrayLike, "3"], delta: Float[ArrayLike, "2"]) -> Float[Array, "3"]:
    """Unit vector reached from ``n0`` by the exponential map along ``delta`` in its tangent plane.

    Two unconstrained parameters for a direction on the sphere, as used for
    the glass normal in calibration: ``delta = 0`` is ``n0`` exactly.
    """
    tangent = delta @ tangent_basis(n0)
    angle2 = jnp.sum(tangent * tangent)
    small = angle2 < 1e-12
    angle = jnp.sqrt(jnp.where(small, 1.0, angle2))
    sinc = jnp.where(small, 1.0 - angle2 / 6.0, jnp.sin(angle) / angle)
    cos = jnp.where(small, 1.0 - angle2 / 2.0, jnp.cos(angle))
    return cos * n0 + sinc * tangent
