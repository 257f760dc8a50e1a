"""First-order uncertainty of triangulated points and lengths, by JAX Jacobians.

A 3D keypoint ``p = T(u, θ)`` is the triangulation of its four pixel
coordinates ``u = (u_l, v_l, u_r, v_r)`` through a rig with parameters ``θ``
(glass, stereo pose, intrinsics: :mod:`fishnb.calibration.covariance`).  With
independent pixel errors of standard deviation ``σ_l`` in the left image and
``σ_r`` in the right one (the same along both axes) and the rig's covariance
``Σ_θ``, to first order

    Σ_p = J_u diag(σ_l², σ_l², σ_r², σ_r²) J_uᵀ + J_θ Σ_θ J_θᵀ,    J_u = ∂T/∂u,  J_θ = ∂T/∂θ.

A length ``L = |p_a - p_b|`` with unit direction ``e = (p_a - p_b) / L``
moves by ``dL = eᵀ (dp_a - dp_b)``: the pixel errors of its two ends are
independent, the rig is shared by both, so

    σ_L² = eᵀ (Σ_a^u + Σ_b^u) e  +  g Σ_θ gᵀ,    g = eᵀ (J_θ,a - J_θ,b),

with ``Σ^u = J_u diag(σ²) J_uᵀ`` the pixel part of each end's covariance.
The Jacobians are reverse-mode (three vector-Jacobian products per point,
whatever the number of rig parameters), vmapped over the points.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike
from jaxtyping import Array, Bool, Float


class PointJacobians(NamedTuple):
    """Triangulated points and their Jacobians.

    Attributes:
        p_world: points (mm, world frame), NaN where invalid.
        jac_px: ``∂p / ∂(u_l, v_l, u_r, v_r)`` (mm/px).
        jac_theta: ``∂p / ∂θ`` (mm per parameter unit); ``P = 0`` without rig parameters.
        valid: the point could be triangulated.
    """

    p_world: Float[ArrayLike, "n 3"]
    jac_px: Float[ArrayLike, "n 3 4"]
    jac_theta: Float[ArrayLike, "n 3 P"]
    valid: Bool[ArrayLike, "n"]


def point_jacobians(point_fn, theta: Float[ArrayLike, "P"], uv_left: Float[ArrayLike, "n 2"], uv_right: Float[ArrayLike, "n 2"]) -> PointJacobians:
    """:class:`PointJacobians` of ``point_fn(theta, uv_left (2,), uv_right (2,)) -> (p_world (3,), valid)`` at every pixel pair.

    Invalid points get zero Jacobians (their pixels are replaced by the first
    valid pair's before differentiating, so that no NaN flows through a
    gradient) and NaN points.
    """

    def one(uv_pair):
        value = lambda th, uv: point_fn(th, uv[:2], uv[2:])[0]
        jac_theta, jac_px = jax.jacrev(value, argnums=(0, 1))(theta, uv_pair)
        return jac_px, jac_theta

    uv = jnp.concatenate([uv_left, uv_right], axis=-1)
    p_world, valid = jax.vmap(lambda pair: point_fn(theta, pair[:2], pair[2:]))(uv)
    safe = jnp.where(valid[:, None], uv, uv[jnp.argmax(valid)])
    jac_px, jac_theta = jax.vmap(one)(safe)
    zero = lambda a: jnp.where(valid.reshape(-1, *([1] * (a.ndim - 1))), a, 0.0)
    return PointJacobians(jnp.where(valid[:, None], p_world, jnp.nan), zero(jac_px), zero(jac_theta), valid)


def pixel_variances(sd_left_px: Float[ArrayLike, "*batch"], sd_right_px: Float[ArrayLike, "*batch"]) -> Float[Array, "*batch 4"]:
    """Diagonal of the pixel covariance ``(σ_l², σ_l², σ_r², σ_r²)`` (px²)."""
    left, right = jnp.square(sd_left_px), jnp.square(sd_right_px)
    return jnp.stack([left, left, right, right], axis=-1)


def pixel_covariance(jac_px: Float[ArrayLike, "*batch 3 4"], variances_px2: Float[ArrayLike, "*batch 4"]) -> Float[Array, "*batch 3 3"]:
    """``Σ^u = J_u diag(σ²) J_uᵀ`` (mm²): the point covariance from pixel noise alone."""
    return jnp.einsum("...ik,...k,...jk->...ij", jac_px, variances_px2, jac_px)


def rig_covariance(jac_theta: Float[ArrayLike, "*batch 3 P"], cov_theta: Float[ArrayLike, "P P"]) -> Float[Array, "*batch 3 3"]:
    """``J_θ Σ_θ J_θᵀ`` (mm²): the point covariance from the rig's uncertainty alone."""
    return jnp.einsum("...ik,kl,...jl->...ij", jac_theta, cov_theta, jac_theta)


class LengthVariance(NamedTuple):
    """The two parts of a length's variance (mm²), which add up to ``σ_L²``."""

    keypoints_mm2: Float[ArrayLike, "*batch"]
    rig_mm2: Float[ArrayLike, "*batch"]

    @property
    def sd_mm(self) -> Float[ArrayLike, "*batch"]:
        # ** keeps numpy parts numpy: an eager jnp call compiles once per array size
        return (self.keypoints_mm2 + self.rig_mm2) ** 0.5


def length_direction(a: PointJacobians, b: PointJacobians) -> Float[Array, "n 3"]:
    """``e = (p_a - p_b) / |p_a - p_b|``, the unit vector along each length."""
    difference = a.p_world - b.p_world
    return difference / jnp.linalg.norm(difference, axis=-1, keepdims=True)


def length_gradient(a: PointJacobians, b: PointJacobians) -> Float[Array, "n P"]:
    """``g = ∂L/∂θ = eᵀ (J_θ,a - J_θ,b)``: how each length moves with the rig's parameters."""
    return jnp.einsum("ni,nip->np", length_direction(a, b), a.jac_theta - b.jac_theta)


def length_variance(
    a: PointJacobians, b: PointJacobians, variances_a_px2: Float[ArrayLike, "n 4"], variances_b_px2: Float[ArrayLike, "n 4"], cov_theta: Float[ArrayLike, "P P"]
) -> LengthVariance:
    """Variance of ``|p_a - p_b|`` from the pixel noise of both ends and the shared rig (module docstring)."""
    e = length_direction(a, b)
    cov_px = pixel_covariance(a.jac_px, variances_a_px2) + pixel_covariance(b.jac_px, variances_b_px2)
    g = length_gradient(a, b)
    return LengthVariance(jnp.einsum("ni,nij,nj->n", e, cov_px, e), jnp.einsum("np,pq,nq->n", g, cov_theta, g))
