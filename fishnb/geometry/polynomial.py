"""Reference forward projection through a flat port by a 12th-degree polynomial.

Agrawal, Ramalingam, Taguchi and Ganapathy (CVPR 2012, "A theory of
multi-layer flat refractive geometry") show that, for two interfaces,
projecting a point means solving a polynomial of degree 12.  In the plane of
incidence, with ``X = tan(theta_air)``, ``E = r - h_air X``, ``G = h_glass
mu_g X``, ``W = h_water mu_w X``, ``P = 1 + (1 - mu_g^2) X^2`` and
``Q = 1 + (1 - mu_w^2) X^2`` the ray condition is ``E - G/sqrt(P) =
W/sqrt(Q)``.  Squaring twice removes both roots:

    4 E^2 G^2 P Q^2 = (E^2 P Q + G^2 Q - W^2 P)^2,

a polynomial of degree 12 in ``X``.  Its roots are the eigenvalues of the
companion matrix (all points at once); the physical root is the real one
that satisfies the unsquared condition best.  With ``thickness = 0`` the
polynomial is a perfect square, its physical root is double and the
eigenvalues give it to only about half the float64 digits - one reason the
polynomial route is called fragile.  fishnb uses the Newton solve
of :mod:`fishnb.geometry.port`; this module is the reference that tests and
notebook 01 compare it with, in accuracy and speed.
"""

import jax.numpy as jnp
from jax.typing import ArrayLike
from jaxtyping import Array, Bool, Float

from fishnb.geometry.camera import Camera, direction_to_pixel
from fishnb.geometry.port import FlatPort, air_direction, incidence_plane

DEGREE = 12


def _polymul(a: Float[ArrayLike, "*batch m"], b: Float[ArrayLike, "*batch n"]) -> Float[Array, "*batch m+n-1"]:
    """Product of batched polynomials, coefficients lowest degree first."""
    m, n = a.shape[-1], b.shape[-1]
    batch = jnp.broadcast_shapes(a.shape[:-1], b.shape[:-1])
    out = jnp.zeros((*batch, m + n - 1))
    for i in range(m):
        out = out.at[..., i : i + n].add(a[..., i : i + 1] * b)
    return out


def _polyadd(*polys):
    degree = max(p.shape[-1] for p in polys)
    return sum(jnp.pad(p, [(0, 0)] * (p.ndim - 1) + [(0, degree - p.shape[-1])]) for p in polys)


def refraction_polynomial(port: FlatPort, h_air, h_water, radial) -> Float[Array, "*batch 13"]:
    """Coefficients (lowest first) of the degree-12 polynomial in ``X = tan(theta_air)``.

    Lengths are divided by the total depth first, which keeps the
    coefficients of order one.
    """
    scale = h_air + port.thickness + h_water
    h_a, h_g, h_w, r = h_air / scale, port.thickness / scale, h_water / scale, radial / scale
    mu_g, mu_w = port.n_air / port.n_glass, port.n_air / port.n_water
    zero, one = jnp.zeros_like(r), jnp.ones_like(r)
    E = jnp.stack([r, -h_a * one], axis=-1)
    G = jnp.stack([zero, h_g * mu_g * one], axis=-1)
    W = jnp.stack([zero, h_w * mu_w * one], axis=-1)
    P = jnp.stack([one, zero, (1 - mu_g**2) * one], axis=-1)
    Q = jnp.stack([one, zero, (1 - mu_w**2) * one], axis=-1)
    E2, G2, W2 = _polymul(E, E), _polymul(G, G), _polymul(W, W)
    rhs = _polyadd(_polymul(_polymul(E2, P), Q), _polymul(G2, Q), -_polymul(W2, P))
    lhs = 4.0 * _polymul(_polymul(_polymul(E2, G2), P), _polymul(Q, Q))
    return _polyadd(_polymul(rhs, rhs), -lhs)


def polynomial_roots(coefficients: Float[ArrayLike, "*batch n"]) -> Array:
    """Complex roots of batched polynomials by companion-matrix eigenvalues."""
    monic = coefficients[..., :-1] / coefficients[..., -1:]
    degree = monic.shape[-1]
    batch = monic.shape[:-1]
    companion = jnp.zeros((*batch, degree, degree))
    companion = companion.at[..., jnp.arange(1, degree), jnp.arange(degree - 1)].set(1.0)
    companion = companion.at[..., :, -1].set(-monic)
    return jnp.linalg.eigvals(companion)


def project_polynomial(
    camera: Camera, port: FlatPort, p_world: Float[ArrayLike, "*batch 3"]
) -> tuple[Float[Array, "*batch 2"], Bool[Array, "*batch"]]:
    """Pixels of water points via the degree-12 polynomial (reference for :func:`fishnb.geometry.port.project`)."""
    plane = incidence_plane(camera, port, p_world)
    h_air = jnp.where(plane.valid, plane.h_air, 1.0)
    h_water = jnp.where(plane.valid, plane.h_water, 1.0)
    coefficients = refraction_polynomial(port, h_air, h_water, plane.radial_mm)
    roots = polynomial_roots(coefficients)
    # Squaring added spurious roots: keep the real, non-negative root that
    # satisfies the unsquared ray condition best.
    x = roots.real
    mu = jnp.stack([port.n_air / port.n_glass, port.n_air / port.n_water])
    h = jnp.stack([jnp.broadcast_to(port.thickness, h_water.shape), h_water], axis=-1)[..., None, :]
    f = h_air[..., None] * x + jnp.sum(h * mu * x[..., None] / jnp.sqrt(1 + (1 - mu**2) * (x * x)[..., None]), -1)
    residual = jnp.abs(f - plane.radial_mm[..., None])
    scale = jnp.maximum(jnp.abs(roots), 1.0)
    plausible = (jnp.abs(roots.imag) < 1e-6 * scale) & (x >= -1e-12)
    best = jnp.argmin(jnp.where(plausible, residual, jnp.inf), axis=-1)
    slope = jnp.take_along_axis(x, best[..., None], axis=-1)[..., 0]
    found = jnp.any(plausible, axis=-1)
    uv, in_front = direction_to_pixel(camera, air_direction(port, plane, slope))
    valid = plane.valid & in_front & found
    return jnp.where(valid[..., None], uv, jnp.nan), valid
