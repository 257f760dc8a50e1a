"""Pinhole camera with OpenCV's lens distortion, in JAX.

A camera maps a world point to its frame by ``p_cam = R_cam_world @ p_world +
t_cam_world`` (OpenCV's convention), divides by depth, distorts the normalised
point with OpenCV's rational/thin-prism/tilted model and applies ``K``.

Every function works on any leading batch shape and is jit-, vmap- and
grad-friendly.  Points behind the camera give NaN and ``valid = False``.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
from jax.typing import ArrayLike
from jaxtyping import Array, Bool, Float

# OpenCV's distortion vector lengths and their order:
# k1 k2 p1 p2 [k3 [k4 k5 k6 [s1 s2 s3 s4 [tau_x tau_y]]]]
DIST_LENGTHS = (4, 5, 8, 12, 14)

# Newton steps for undistortion.  Newton converges quadratically from the
# distorted point; 12 steps reach machine precision even at the corners of a
# 6 mm lens on a 2448x2048 sensor with k1 = -0.4, and the residual test below
# marks the (rare) pixels where the polynomial folds back as invalid.
_UNDISTORT_STEPS = 12
_UNDISTORT_TOL = 1e-9  # normalised units, ~1e-6 px for f ~ 1000 px


class Camera(eqx.Module):
    """Intrinsics, distortion and pose of one camera.

    Attributes:
        K: 3x3 camera matrix (px).
        dist: the 14 OpenCV distortion coefficients (shorter inputs are
            zero-padded by :meth:`create`; ``n_dist`` remembers the length).
        R_cam_world: rotation world -> camera.
        t_cam_world: translation world -> camera (mm).
        size: image ``(width, height)`` in px.
        n_dist: how many coefficients the source had (4, 5, 8, 12 or 14).
    """

    K: Float[ArrayLike, "3 3"]
    dist: Float[ArrayLike, "14"]
    R_cam_world: Float[ArrayLike, "3 3"]
    t_cam_world: Float[ArrayLike, "3"]
    size: tuple[int, int] = eqx.field(static=True)
    n_dist: int = eqx.field(static=True, default=5)

    @classmethod
    def create(cls, K, dist=(), R=None, t=None, size=(2448, 2048)) -> "Camera":
        """Build a camera from array-likes; ``dist`` may have 0, 4, 5, 8, 12 or 14 entries."""
        dist = jnp.asarray(dist, dtype=float).reshape(-1)
        n_dist = int(dist.shape[0])
        if n_dist not in (0, *DIST_LENGTHS):
            raise ValueError(f"dist has {n_dist} coefficients; OpenCV uses 4, 5, 8, 12 or 14")
        dist14 = jnp.zeros(14).at[:n_dist].set(dist)
        R = jnp.eye(3) if R is None else jnp.asarray(R, dtype=float)
        t = jnp.zeros(3) if t is None else jnp.asarray(t, dtype=float).reshape(3)
        return cls(jnp.asarray(K, dtype=float), dist14, R, t, (int(size[0]), int(size[1])), max(n_dist, 4))

    @property
    def centre_world(self) -> Float[Array, "3"]:
        """Camera centre in the world frame, ``-R^T t``."""
        return -self.R_cam_world.T @ self.t_cam_world

    @property
    def optical_axis_world(self) -> Float[Array, "3"]:
        """Unit viewing direction (camera +z) in the world frame."""
        return self.R_cam_world[2]

    def dist_coefficients(self) -> Float[Array, "n"]:
        """The distortion vector at its original OpenCV length."""
        return self.dist[: self.n_dist]


def _tilt_matrix(tau_x, tau_y):
    """OpenCV's tilted-sensor projection matrix (``computeTiltProjectionMatrix``)."""
    cx, sx = jnp.cos(tau_x), jnp.sin(tau_x)
    cy, sy = jnp.cos(tau_y), jnp.sin(tau_y)
    rot_x = jnp.array([[1.0, 0.0, 0.0], [0.0, cx, sx], [0.0, -sx, cx]])
    rot_y = jnp.array([[cy, 0.0, -sy], [0.0, 1.0, 0.0], [sy, 0.0, cy]])
    rot_xy = rot_y @ rot_x
    proj_z = jnp.array(
        [[rot_xy[2, 2], 0.0, -rot_xy[0, 2]], [0.0, rot_xy[2, 2], -rot_xy[1, 2]], [0.0, 0.0, 1.0]]
    )
    return proj_z @ rot_xy


def distort(dist: Float[ArrayLike, "14"], xy: Float[ArrayLike, "*batch 2"]) -> Float[Array, "*batch 2"]:
    """Apply OpenCV's distortion to normalised image points ``xy = (X/Z, Y/Z)``.

    ``x'' = x r(x) + tangential + thin prism`` with the rational radial factor
    ``(1 + k1 r^2 + k2 r^4 + k3 r^6) / (1 + k4 r^2 + k5 r^4 + k6 r^6)``, then the
    tilted-sensor homography when ``tau_x, tau_y`` are non-zero.
    """
    k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4, tau_x, tau_y = dist
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    r4 = r2 * r2
    radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) + s1 * r2 + s2 * r4
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y + s3 * r2 + s4 * r4
    tilt = _tilt_matrix(tau_x, tau_y)
    w = tilt[2, 0] * xd + tilt[2, 1] * yd + tilt[2, 2]
    xt = (tilt[0, 0] * xd + tilt[0, 1] * yd + tilt[0, 2]) / w
    yt = (tilt[1, 0] * xd + tilt[1, 1] * yd + tilt[1, 2]) / w
    return jnp.stack([xt, yt], axis=-1)


def fold_radius(dist: Float[ArrayLike, "14"], r_max: float = 5.0, n_samples: int = 2000) -> Float[Array, ""]:
    """Radius (normalised units) where the radial distortion stops increasing.

    Beyond the fold, ``r (1 + k1 r^2 + ...) / (1 + k4 r^2 + ...)`` turns back
    and points far outside the field of view land inside the image; fishnb
    treats them as not visible.  Returns ``r_max`` (about 79 degrees) when
    there is no fold before it.
    """
    # A validity threshold, not a quantity to differentiate: no tangents flow through it.
    dist = jax.lax.stop_gradient(dist)
    k1, k2, k3, k4, k5, k6 = dist[0], dist[1], dist[4], dist[5], dist[6], dist[7]
    r = jnp.linspace(0.0, r_max, n_samples)
    r2 = r * r
    g = r * (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
    decreasing = jnp.diff(g) <= 0
    first = jnp.argmax(decreasing)
    return jnp.where(jnp.any(decreasing), r[first], r_max)


def undistort(
    dist: Float[ArrayLike, "14"], xy_distorted: Float[ArrayLike, "*batch 2"]
) -> tuple[Float[Array, "*batch 2"], Bool[Array, "*batch"]]:
    """Invert :func:`distort` by Newton's method on the 2x2 system.

    Returns the normalised undistorted points and a mask that is False where
    Newton did not reach the tolerance (beyond the fold of the distortion
    polynomial); those points are NaN.  Derivatives are implicit
    (:func:`_newton_undistort`), not through the iterations.
    """
    xy = _newton_undistort(dist, xy_distorted)
    error = jnp.linalg.norm(distort(dist, xy) - xy_distorted, axis=-1)
    valid = (error < _UNDISTORT_TOL) & (jnp.sum(xy * xy, -1) < fold_radius(dist) ** 2)
    return jnp.where(valid[..., None], xy, jnp.nan), valid


def _solve_2x2(col_x, col_y, rhs):
    """``[col_x col_y]⁻¹ rhs`` for every point (Cramer's rule)."""
    a, c = col_x[..., 0], col_x[..., 1]
    b, d = col_y[..., 0], col_y[..., 1]
    det = a * d - b * c
    return jnp.stack([(d * rhs[..., 0] - b * rhs[..., 1]) / det, (a * rhs[..., 1] - c * rhs[..., 0]) / det], axis=-1)


@jax.custom_jvp
def _newton_undistort(dist, xy_distorted):
    """``_UNDISTORT_STEPS`` Newton steps on ``distort(dist, xy) = xy_distorted`` from ``xy = xy_distorted``."""

    def newton_step(xy, _):
        residual, col_x, col_y = pointwise_jacobian(lambda p: distort(dist, p) - xy_distorted, xy)
        return xy - _solve_2x2(col_x, col_y, residual), None

    xy, _ = jax.lax.scan(newton_step, xy_distorted, None, length=_UNDISTORT_STEPS)
    return xy


@_newton_undistort.defjvp
def _newton_undistort_jvp(primals, tangents):
    """Implicit derivative at the root: ``∂distort/∂xy · dxy + ∂distort/∂dist · ddist = dxy_distorted``.

    Newton converges to float64 precision, so this is the derivative of the
    exact inverse, at the cost of one 2x2 solve instead of a pass through
    every iteration.
    """
    dist, xy_distorted = primals
    d_dist, d_distorted = tangents
    xy = _newton_undistort(dist, xy_distorted)
    _, col_x, col_y = pointwise_jacobian(lambda p: distort(dist, p), xy)
    _, moved = jax.jvp(lambda d: distort(d, xy), (dist,), (d_dist,))
    return xy, _solve_2x2(col_x, col_y, d_distorted - moved)


def pointwise_jacobian(f, xy: Float[ArrayLike, "*batch 2"]):
    """Value and the two Jacobian columns of a map that acts on each 2-vector alone.

    One forward-mode pass per input axis gives the 2x2 Jacobian of every point
    of the batch at once, without materialising a batch-by-batch Jacobian.
    """
    e_x = jnp.zeros_like(xy).at[..., 0].set(1.0)
    e_y = jnp.zeros_like(xy).at[..., 1].set(1.0)
    value, col_x = jax.jvp(f, (xy,), (e_x,))
    _, col_y = jax.jvp(f, (xy,), (e_y,))
    return value, col_x, col_y


def pixel_to_normalised(camera: Camera, uv_px: Float[ArrayLike, "*batch 2"]) -> tuple[Float[Array, "*batch 2"], Bool[Array, "*batch"]]:
    """Undistorted normalised coordinates ``(X/Z, Y/Z)`` of pixels."""
    K = camera.K
    y = (uv_px[..., 1] - K[1, 2]) / K[1, 1]
    x = (uv_px[..., 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
    return undistort(camera.dist, jnp.stack([x, y], axis=-1))


def normalised_to_pixel(camera: Camera, xy: Float[ArrayLike, "*batch 2"]) -> Float[Array, "*batch 2"]:
    """Pixels of undistorted normalised coordinates (distortion, then ``K``)."""
    xd = distort(camera.dist, xy)
    K = camera.K
    u = K[0, 0] * xd[..., 0] + K[0, 1] * xd[..., 1] + K[0, 2]
    v = K[1, 1] * xd[..., 1] + K[1, 2]
    return jnp.stack([u, v], axis=-1)


def direction_to_pixel(camera: Camera, d_world: Float[ArrayLike, "*batch 3"]) -> tuple[Float[Array, "*batch 2"], Bool[Array, "*batch"]]:
    """Pixel seen along a world direction from the camera centre.

    Invalid when the direction points backwards or lies beyond the fold of the
    lens distortion (:func:`fold_radius`).
    """
    R = camera.R_cam_world
    # Written out per component: XLA vectorises these over the batch far
    # better than a matrix product with a minor axis of 3.
    d = [d_world[..., i] for i in range(3)]
    x_cam, y_cam, z_cam = (R[k, 0] * d[0] + R[k, 1] * d[1] + R[k, 2] * d[2] for k in range(3))
    in_front = z_cam > 0
    z = jnp.where(in_front, z_cam, 1.0)
    xy = jnp.stack([x_cam / z, y_cam / z], axis=-1)
    valid = in_front & (jnp.sum(xy * xy, -1) < fold_radius(camera.dist) ** 2)
    uv = normalised_to_pixel(camera, xy)
    return jnp.where(valid[..., None], uv, jnp.nan), valid


def project_in_air(camera: Camera, p_world: Float[ArrayLike, "*batch 3"]) -> tuple[Float[Array, "*batch 2"], Bool[Array, "*batch"]]:
    """Pinhole projection (no refraction) of world points to pixels."""
    return direction_to_pixel(camera, p_world - camera.centre_world)


def pixel_to_direction(camera: Camera, uv_px: Float[ArrayLike, "*batch 2"]) -> tuple[Float[Array, "*batch 3"], Bool[Array, "*batch"]]:
    """Unit world direction of the ray through each pixel (from the camera centre)."""
    xy, valid = pixel_to_normalised(camera, uv_px)
    d_cam = jnp.concatenate([xy, jnp.ones_like(xy[..., :1])], axis=-1)
    d_cam = d_cam / jnp.linalg.norm(d_cam, axis=-1, keepdims=True)
    return d_cam @ camera.R_cam_world, valid
