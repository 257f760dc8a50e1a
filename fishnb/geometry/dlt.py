"""Direct linear transformation (DLT) cameras: 11 coefficients per view, no lens, no port.

A DLT camera (Abdel-Aziz & Karara 1971) maps a world point ``(x, y, z)`` to
pixels by the 3x4 projection matrix with its last entry fixed to 1::

    u = (L1 x + L2 y + L3 z + L4) / w,    v = (L5 x + L6 y + L7 z + L8) / w,
    w = L9 x + L10 y + L11 z + 1.

The coefficient order is the one of StereoMorph's ``cal.coeff`` and of
Hedrick's DLTdv.  Fixing ``P[2, 3] = 1`` puts the world origin (normally a
corner of the calibration board) at ``w = 1``: in front of the camera, so a
point is in front exactly where ``w > 0``.

Triangulation follows StereoMorph's ``dltReconstruct``: each view gives two
equations linear in the point, ``(u L9 - L1) x + (u L10 - L2) y + (u L11 -
L3) z = L4 - u`` and the same with ``v`` and ``L5..L8``; the four are solved
by linear least squares (the normal equations, as StereoMorph does).  An
optional Gauss-Newton refinement then minimises the reprojection error.

A DLT calibrated under water absorbs the refraction of a flat port only
approximately (the port is not a pinhole); :func:`fit_dlt_to_view` finds the
best DLT of any fishnb camera and port, and shows how well it fits.
"""

from collections.abc import Mapping

import equinox as eqx
import jax
import jax.numpy as jnp
from jax.typing import ArrayLike
from jaxtyping import Array, Bool, Float

from fishnb.geometry.camera import Camera
from fishnb.geometry.port import FlatPort, Ray, backproject
from fishnb.geometry.triangulate import Triangulation, closest_point

# Gauss-Newton steps of the optional refinement.  The linear solution is
# within a fraction of a pixel of the optimum for image noise of a few
# pixels, and Gauss-Newton converges quadratically from there: 3 steps reach
# 1e-9 px on the tests' rigs; 8 leave a margin for wide baselines.
REFINE_STEPS = 8
# Smallest |det(A^T A)| / (trace/3)^3 of the 4x3 system accepted as two
# distinct views of the point (parallel rays make it singular).
_CONDITION_MIN = 1e-12


class DLTCamera(eqx.Module):
    """The 11 DLT coefficients of one view.

    Attributes:
        coefficients: ``L1 .. L11`` (pixels per world unit, and 1/world unit for ``L9 .. L11``).
        size: image ``(width, height)`` in px, or None when unknown.
    """

    coefficients: Float[ArrayLike, "11"]
    size: tuple[int, int] | None = eqx.field(static=True, default=None)

    @classmethod
    def create(cls, coefficients, size=None) -> "DLTCamera":
        coefficients = jnp.asarray(coefficients, dtype=float).reshape(11)
        return cls(coefficients, None if size is None else (int(size[0]), int(size[1])))

    @classmethod
    def from_camera(cls, camera: Camera, origin_world=(0.0, 0.0, 0.0)) -> "DLTCamera":
        """The DLT of a pinhole camera's ``K [R | t]``, in a world frame moved to ``origin_world``.

        Lens distortion cannot be represented and is ignored.  The new origin
        must lie in front of the camera (``P[2, 3]`` is normalised to 1); a
        fishnb rig's left camera sits at the world origin, so pass a point in
        the scene, e.g. ``(0, 0, 300)``.
        """
        origin = jnp.asarray(origin_world, dtype=float)
        P = camera.K @ jnp.concatenate([camera.R_cam_world, (camera.R_cam_world @ origin + camera.t_cam_world)[:, None]], 1)
        return cls.create(matrix_to_coefficients(P), camera.size)

    def as_pinhole(self) -> tuple[Float[Array, "3 3"], Float[Array, "3 3"], Float[Array, "3"]]:
        """``K, R_cam_world, t_cam_world`` of the pinhole camera this DLT is (the inverse of :meth:`from_camera`).

        ``P = s K [R | t]`` with ``s = |P[2, :3]|`` (the third row of ``K R``
        is R's, a unit vector): ``K R`` is the RQ decomposition of ``P[:, :3] / s``
        (a QR decomposition of the row-reversed transpose), with signs that
        make K's diagonal positive; ``t = K^-1 P[:, 3] / s``.  Skew, if the DLT
        has any, stays in ``K[0, 1]``; R has determinant -1 where the world
        frame is left-handed.
        """
        P = self.matrix / jnp.linalg.norm(self.matrix[2, :3])
        reverse = jnp.eye(3)[::-1]
        q, r = jnp.linalg.qr((reverse @ P[:, :3]).T)
        K, R = reverse @ r.T @ reverse, reverse @ q.T
        signs = jnp.sign(jnp.diag(K))
        K, R = K * signs[None, :], signs[:, None] * R
        return K, R, jnp.linalg.solve(K, P[:, 3])

    @property
    def matrix(self) -> Float[Array, "3 4"]:
        """The projection matrix ``[[L1 L2 L3 L4], [L5 L6 L7 L8], [L9 L10 L11 1]]``."""
        return jnp.append(self.coefficients, 1.0).reshape(3, 4)

    @property
    def centre_world(self) -> Float[Array, "3"]:
        """Camera centre ``-M^-1 p4`` (``M`` the left 3x3 block, ``p4`` the last column)."""
        P = self.matrix
        return -jnp.linalg.solve(P[:, :3], P[:, 3])


def matrix_to_coefficients(P: Float[ArrayLike, "3 4"]) -> Float[Array, "11"]:
    """The 11 coefficients of a projection matrix, normalised so that ``P[2, 3] = 1``."""
    return (P / P[2, 3]).reshape(12)[:11]


def dlt_project(camera: DLTCamera, p_world: Float[ArrayLike, "*batch 3"]) -> tuple[Float[Array, "*batch 2"], Bool[Array, "*batch"]]:
    """Pixels of world points; NaN and ``valid = False`` behind the camera (``w <= 0``)."""
    P = camera.matrix
    h = p_world @ P[:, :3].T + P[:, 3]
    valid = h[..., 2] > 0
    w = jnp.where(valid, h[..., 2], 1.0)
    uv = h[..., :2] / w[..., None]
    return jnp.where(valid[..., None], uv, jnp.nan), valid


def dlt_backproject(camera: DLTCamera, uv_px: Float[ArrayLike, "*batch 2"]) -> Ray:
    """Rays from the camera centre through pixels: direction ``M^-1 (u, v, 1)``, along which ``w`` grows."""
    P = camera.matrix
    homogeneous = jnp.concatenate([uv_px, jnp.ones_like(uv_px[..., :1])], -1)
    direction = homogeneous @ jnp.linalg.inv(P[:, :3]).T
    direction = direction / jnp.linalg.norm(direction, axis=-1, keepdims=True)
    valid = jnp.all(jnp.isfinite(uv_px), -1)
    return Ray(jnp.broadcast_to(camera.centre_world, direction.shape), direction, valid)


def _linear_system(cameras, uv_views):
    """The stacked ``A (..., 2V, 3)`` and ``b (..., 2V)`` of dltReconstruct for V views."""
    rows, rhs = [], []
    for camera, uv in zip(cameras, uv_views):
        L = camera.coefficients
        u, v = uv[..., 0:1], uv[..., 1:2]
        rows += [u * L[8:11] - L[0:3], v * L[8:11] - L[4:7]]
        rhs += [L[3] - uv[..., 0], L[7] - uv[..., 1]]
    return jnp.stack(rows, -2), jnp.stack(rhs, -1)


def dlt_linear_point(cameras, uv_views) -> tuple[Float[Array, "*batch 3"], Bool[Array, "*batch"]]:
    """Least-squares point of the DLT equations of all views, and whether the system is well posed.

    Solves the normal equations ``A^T A p = A^T b`` as StereoMorph's
    ``dltReconstruct`` does; ill posed (NaN, invalid) where a pixel is not
    finite or the rays are (nearly) parallel.
    """
    A, b = _linear_system(cameras, uv_views)
    finite = jnp.all(jnp.isfinite(A), (-1, -2)) & jnp.all(jnp.isfinite(b), -1)
    A = jnp.where(finite[..., None, None], A, 0.0)
    b = jnp.where(finite[..., None], b, 0.0)
    normal = jnp.swapaxes(A, -1, -2) @ A
    scale = jnp.trace(normal, axis1=-2, axis2=-1) / 3.0
    well_posed = finite & (jnp.abs(jnp.linalg.det(normal)) > _CONDITION_MIN * jnp.maximum(scale, 1e-300) ** 3)
    normal = jnp.where(well_posed[..., None, None], normal, jnp.eye(3))
    point = jnp.linalg.solve(normal, (jnp.swapaxes(A, -1, -2) @ b[..., None]))[..., 0]
    return jnp.where(well_posed[..., None], point, jnp.nan), well_posed


def _reprojection(left, right, p_world, uv_left, uv_right):
    a, ok_left = dlt_project(left, p_world)
    b, ok_right = dlt_project(right, p_world)
    error = jnp.stack([jnp.linalg.norm(a - uv_left, axis=-1), jnp.linalg.norm(b - uv_right, axis=-1)], -1)
    return error, ok_left & ok_right


def _gauss_newton(left, right, p0, uv_left, uv_right, steps):
    """``steps`` Gauss-Newton steps on the four reprojection residuals of each point (vmapped)."""

    def residuals(p, uv_l, uv_r):
        return jnp.concatenate([dlt_project(left, p)[0] - uv_l, dlt_project(right, p)[0] - uv_r])

    def one(p, uv_l, uv_r):
        def step(p, _):
            r = residuals(p, uv_l, uv_r)
            J = jax.jacfwd(residuals)(p, uv_l, uv_r)
            return p - jnp.linalg.solve(J.T @ J, J.T @ r), None

        return jax.lax.scan(step, p, None, length=steps)[0]

    flat = lambda a, k: a.reshape(-1, k)
    return jax.vmap(one)(flat(p0, 3), flat(uv_left, 2), flat(uv_right, 2)).reshape(p0.shape)


def dlt_triangulate(
    left: DLTCamera,
    right: DLTCamera,
    uv_left: Float[ArrayLike, "*batch 2"],
    uv_right: Float[ArrayLike, "*batch 2"],
    refine: bool = False,
    steps: int = REFINE_STEPS,
) -> Triangulation:
    """Triangulate pixel pairs with two DLT cameras.

    The point is StereoMorph's linear least-squares solution; with
    ``refine=True`` it is polished by ``steps`` Gauss-Newton steps on the
    reprojection error and the refined point is kept where that error drops.
    ``ray_gap_mm`` is the closest distance between the two pixel rays (in
    world units); ``valid`` needs a well-posed system and the point in front
    of both cameras.
    """
    uv_left, uv_right = jnp.broadcast_arrays(jnp.asarray(uv_left, float), jnp.asarray(uv_right, float))
    point, valid = dlt_linear_point((left, right), (uv_left, uv_right))
    errors, ok = _reprojection(left, right, point, uv_left, uv_right)
    if refine:
        start = jnp.where(valid[..., None], point, 0.0)
        refined = _gauss_newton(left, right, start, jnp.nan_to_num(uv_left), jnp.nan_to_num(uv_right), steps)
        refined_errors, refined_ok = _reprojection(left, right, refined, uv_left, uv_right)
        better = valid & refined_ok & (jnp.sum(refined_errors**2, -1) < jnp.sum(errors**2, -1))
        point = jnp.where(better[..., None], refined, point)
        errors = jnp.where(better[..., None], refined_errors, errors)
        ok = ok | better
    _, gap, _ = closest_point(dlt_backproject(left, uv_left), dlt_backproject(right, uv_right))
    valid = valid & ok
    return Triangulation(
        jnp.where(valid[..., None], point, jnp.nan), jnp.where(valid[..., None], errors, jnp.nan), gap, valid
    )


def fit_dlt(p_world: Float[ArrayLike, "m 3"], uv_px: Float[ArrayLike, "m 2"], valid: Bool[ArrayLike, "m"] | None = None) -> Float[Array, "11"]:
    """The 11 coefficients that best map world points to pixels, by linear least squares.

    The classic DLT calibration: each correspondence gives the two equations
    ``L1 x + L2 y + L3 z + L4 - u (L9 x + L10 y + L11 z) = u`` and the same for
    ``v``; needs at least 6 points, not all on one plane.  Rows where
    ``valid`` is False are left out (their equations are zeroed, which keeps
    the shapes fixed for jit).
    """
    keep = jnp.ones(p_world.shape[0], bool) if valid is None else valid
    x = jnp.where(keep[:, None], p_world, 0.0)
    u = jnp.where(keep, uv_px[:, 0], 0.0)[:, None]
    v = jnp.where(keep, uv_px[:, 1], 0.0)[:, None]
    one, zero = keep[:, None].astype(float), jnp.zeros((x.shape[0], 4))
    rows_u = jnp.concatenate([x, one, zero, -u * x], 1)
    rows_v = jnp.concatenate([zero, x, one, -v * x], 1)
    A = jnp.concatenate([rows_u, rows_v], 0)
    b = jnp.concatenate([u[:, 0], v[:, 0]])
    return jnp.linalg.lstsq(A, b)[0]


@eqx.filter_jit
def fit_dlt_to_view(
    camera: Camera,
    port: FlatPort | None,
    origin_world=(0.0, 0.0, 300.0),
    distance_mm=(100.0, 600.0),
    n_pixels=(16, 12),
    n_distances: int = 6,
) -> DLTCamera:
    """The DLT of a fishnb view (camera and port), in a world frame moved to ``origin_world``.

    Samples a pixel grid over the image at ``n_distances`` distances along
    each ray (from where it enters the water, or the camera centre in air)
    and fits :func:`fit_dlt` to the exact pairs.  Exact for a lens-free
    camera in air (a pinhole is a DLT, :meth:`DLTCamera.from_camera`);
    through a flat port or with lens distortion it is the best linear
    approximation over that volume, which is what a DLT calibration with a
    board there finds.
    """
    width, height = camera.size
    u, v = jnp.meshgrid(jnp.linspace(0, width - 1, n_pixels[0]), jnp.linspace(0, height - 1, n_pixels[1]))
    uv = jnp.stack([u.ravel(), v.ravel()], -1)
    ray = backproject(camera, port, uv)
    along = jnp.linspace(*distance_mm, n_distances)
    p_world = ray.origin[None] + along[:, None, None] * ray.direction[None]
    valid = jnp.broadcast_to(ray.valid, (n_distances, uv.shape[0])).reshape(-1)
    uv_all = jnp.broadcast_to(uv, (n_distances, *uv.shape)).reshape(-1, 2)
    shifted = jnp.nan_to_num(p_world.reshape(-1, 3)) - jnp.asarray(origin_world, dtype=float)
    return DLTCamera.create(fit_dlt(shifted, uv_all, valid), camera.size)


class DLTRig(eqx.Module):
    """Two DLT cameras in one world frame (the calibration board's), with the rig's interface.

    ``extra`` keeps what a calibration file holds beside the coefficients
    (view names, board, errors) so that a file written back keeps it.
    """

    left: DLTCamera
    right: DLTCamera
    extra: Mapping | None = eqx.field(static=True, default=None)

    def view(self, side: str) -> DLTCamera:
        if side == "left":
            return self.left
        if side == "right":
            return self.right
        raise ValueError(f"side must be 'left' or 'right', not {side!r}")

    def project(self, p_world):
        """Pixels of world points in both images: ``(uv_left, uv_right, valid_left, valid_right)``."""
        p_world = jnp.asarray(p_world, float)
        uv_left, ok_left = dlt_project(self.left, p_world)
        uv_right, ok_right = dlt_project(self.right, p_world)
        return uv_left, uv_right, ok_left, ok_right

    def geometry(self) -> "DLTRig":
        """The two views without ``extra`` (static): what compiled functions take (:meth:`fishnb.rig.StereoRig.geometry`)."""
        return DLTRig(self.left, self.right) if self.extra else self

    def triangulate(self, uv_left, uv_right, refine: bool = False) -> Triangulation:
        """Triangulate pixel pairs (see :func:`dlt_triangulate`)."""
        return _triangulate(self.geometry(), jnp.asarray(uv_left, float), jnp.asarray(uv_right, float), refine)


@eqx.filter_jit
def _triangulate(rig: DLTRig, uv_left, uv_right, refine):
    return dlt_triangulate(rig.left, rig.right, uv_left, uv_right, refine=refine)
