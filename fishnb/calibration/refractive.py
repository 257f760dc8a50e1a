"""Joint refractive calibration: glass normal and distance, stereo pose and every board pose.

The model: a board point ``p_board`` of view ``v`` lies at ``p_world =
R(ω_v) p_board + t_v`` and is seen by each camera at the exact pixel
:func:`fishnb.geometry.project` computes through the flat port.  The
unknowns are

* the glass normal, ``n = perturb_unit(n0, δ)`` (2 parameters on the sphere),
* the distance ``d`` of the air-side surface, ``n · x = d`` (left camera frame),
* the right camera's pose ``(ω_right, t_right)``,
* optionally both cameras' ``fx fy cx cy k1 k2 p1 p2 k3`` (fixed to the
  in-air values by default: under water they trade off against ``d``),
* every board pose ``(ω_v, t_v)``;

glass thickness and refractive indices are the user's measurements.
Levenberg-Marquardt (``optimistix``) minimises the sum of robustified
squared pixel residuals.  A corner's residual ``e`` (px) is scaled to
``e · sqrt(ρ(s²)) / s`` with ``s = |e| / scale`` so that its square is the
robust cost ``ρ`` (Huber or Cauchy, as in Triggs et al. 2000, "Bundle
adjustment - a modern synthesis"), which keeps stray corners from pulling
the fit.

Views are batched with ``vmap`` and padded to a multiple of
``VIEW_BUCKET`` (padding views are pinned by a prior residual), so one
compilation serves every session of similar size.  The Jacobian is
block-sparse: a view's residuals depend on the shared parameters and its
own pose only.  :func:`residuals` has a custom JVP that computes each view's
``(shared + 6)``-column block once by forward mode, so materialising the
full Jacobian for the QR step costs matrix products, not one pass of the
model per parameter.
"""

from dataclasses import dataclass
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx
from jax.flatten_util import ravel_pytree
from jax.typing import ArrayLike
from jaxtyping import Array, Bool, Float

from fishnb.geometry.camera import Camera
from fishnb.geometry.port import FlatPort, project
from fishnb.geometry.rotation import matrix_to_rotvec, perturb_unit, rotvec_to_matrix
from fishnb.padding import padded_multiple

VIEW_BUCKET = 8
INVALID_RESIDUAL_PX = 1000.0  # a corner that cannot be projected (e.g. glass beyond the board)
INTRINSIC_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
SHARED_NAMES = ("normal_a", "normal_b", "distance", "rx_right", "ry_right", "rz_right", "tx_right", "ty_right", "tz_right")
LOSSES = ("linear", "huber", "cauchy")
# Damped normal equations by Cholesky: a tenth of the time of lineax' QR here
# (which builds the full orthogonal factor of the tall Jacobian), and as
# accurate in float64 at these condition numbers (same optimum to 1e-9 mm).
NORMAL_EQUATIONS = lx.Normal(lx.Cholesky())


@dataclass(frozen=True)
class Options:
    """What the refinement fits and how (hashable: it is static under ``jit``)."""

    free_intrinsics: bool = False
    loss: str = "huber"
    loss_scale_px: float = 1.0  # where the robust loss departs from least squares
    max_steps: int = 200

    def shared_names(self) -> tuple[str, ...]:
        if not self.free_intrinsics:
            return SHARED_NAMES
        return SHARED_NAMES + tuple(f"{n}_{side}" for side in ("left", "right") for n in INTRINSIC_NAMES)


class Model(eqx.Module):
    """Everything the residuals need besides the unknowns (arrays only; a pytree)."""

    left: Camera  # in-air calibration: intrinsics (and sizes) of both cameras
    right: Camera
    normal0: Float[ArrayLike, "3"]  # centre of the normal's tangent-plane chart
    thickness: Float[ArrayLike, ""]
    n_air: Float[ArrayLike, ""]
    n_glass: Float[ArrayLike, ""]
    n_water: Float[ArrayLike, ""]
    board_points: Float[ArrayLike, "k 3"]


class Views(NamedTuple):
    """Observed corners of the water shots, padded to a whole number of ``VIEW_BUCKET``."""

    uv_px: Float[ArrayLike, "v 2 k 2"]  # view, camera (left, right), corner
    seen: Bool[ArrayLike, "v 2"]  # the camera found the board
    real: Bool[ArrayLike, "v"]  # False for padding
    anchor: Float[ArrayLike, "v 6"]  # pose that pins a padding view


def pad_poses(poses: np.ndarray, total: int) -> np.ndarray:
    """Pose vectors ``(v, 6)`` padded to ``total`` rows with copies of the first."""
    return np.concatenate([poses, np.tile(poses[:1], (total - len(poses), 1))])


def pad_views(uv_px: np.ndarray, seen: np.ndarray, poses: np.ndarray, total: int | None = None) -> Views:
    """Views ``(v, 2, k, 2)`` padded to ``total`` (default: a multiple of ``VIEW_BUCKET``); padding is pinned at ``poses[0]``."""
    n = uv_px.shape[0]
    extra = (padded_multiple(n, VIEW_BUCKET) if total is None else total) - n
    pad = lambda a, value: np.concatenate([a, np.full((extra, *a.shape[1:]), value, a.dtype)])
    uv = np.where(seen[:, :, None, None], uv_px, 0.0)
    return Views(
        jnp.asarray(pad(uv, 0.0)), jnp.asarray(pad(seen, False)), jnp.asarray(pad(np.ones(n, bool), False)),
        jnp.asarray(pad_poses(poses, n + extra)),
    )


class Shared(NamedTuple):
    """The parameters every view shares, as a pytree; the solver and the covariance see it flattened
    (:meth:`flat`, in :data:`SHARED_NAMES` order, then the intrinsics of :data:`INTRINSIC_NAMES`, left then right)."""

    normal: Float[ArrayLike, "2"]  # δ of ``perturb_unit(normal0, δ)``, the tangent-plane chart at the model's normal0
    distance: Float[ArrayLike, ""]  # of the air-side glass surface, n · x = d (left camera frame, mm)
    right_rotation: Float[ArrayLike, "3"]  # rotation vector of the right camera (world -> camera)
    right_translation: Float[ArrayLike, "3"]
    intrinsics: Float[ArrayLike, "2 9"] | None  # fx fy cx cy k1 k2 p1 p2 k3 of each camera; None: held at the in-air values

    def flat(self) -> Float[Array, "s"]:
        return ravel_pytree(self)[0]

    @staticmethod
    def template(options: "Options") -> "Shared":
        """Zeros of the layout that ``options`` fits."""
        return Shared(jnp.zeros(2), jnp.zeros(()), jnp.zeros(3), jnp.zeros(3), jnp.zeros((2, len(INTRINSIC_NAMES))) if options.free_intrinsics else None)

    @staticmethod
    def unflatten(options: "Options", flat: Float[ArrayLike, "s"]) -> "Shared":
        return ravel_pytree(Shared.template(options))[1](jnp.asarray(flat))

    @staticmethod
    def slices(options: "Options") -> "Shared":
        """Where each block lies in the flat vector (a ``Shared`` of slices; None for held intrinsics)."""
        bounds, start = [], 0
        for block in Shared.template(options):
            size = None if block is None else int(np.size(block))
            bounds.append(None if size is None else slice(start, start + size))
            start += size or 0
        return Shared(*bounds)


def stacked_intrinsics(*cameras: Camera) -> np.ndarray:
    """``fx fy cx cy k1 k2 p1 p2 k3`` (:data:`INTRINSIC_NAMES`) of each camera, ``(n, 9)``."""
    return np.array([[*np.asarray(c.K)[[0, 1, 0, 1], [0, 1, 2, 2]], *np.asarray(c.dist[:5])] for c in cameras])


def camera_with_intrinsics(template: Camera, intrinsics, R, t, n_dist: int) -> Camera:
    """``template`` with pose ``(R, t)`` and, unless None, intrinsics ``fx fy cx cy k1 k2 p1 p2 k3`` (INTRINSIC_NAMES)."""
    if intrinsics is None:
        return Camera(template.K, template.dist, R, t, template.size, n_dist)
    fx, fy, cx, cy = intrinsics[0], intrinsics[1], intrinsics[2], intrinsics[3]
    K = jnp.array([[fx, template.K[0, 1], cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    return Camera(K, template.dist.at[:5].set(intrinsics[4:9]), R, t, template.size, max(n_dist, 5))


def unpack(options: Options, model: Model, shared: Float[ArrayLike, "s"]) -> tuple[Camera, Camera, FlatPort]:
    """Left camera, right camera and port of a flat shared-parameter vector (:class:`Shared`).

    Both cameras get the longer of the two distortion lengths (the extra
    coefficients are zero), so that they stack into one batched projection.
    """
    p = Shared.unflatten(options, shared)
    left_intrinsics, right_intrinsics = (None, None) if p.intrinsics is None else p.intrinsics
    n_dist = max(model.left.n_dist, model.right.n_dist)
    left = camera_with_intrinsics(model.left, left_intrinsics, jnp.eye(3), jnp.zeros(3), n_dist)
    right = camera_with_intrinsics(model.right, right_intrinsics, rotvec_to_matrix(p.right_rotation), p.right_translation, n_dist)
    port = FlatPort(perturb_unit(model.normal0, p.normal), p.distance, model.thickness, model.n_air, model.n_glass, model.n_water)
    return left, right, port


def pack(options: Options, left: Camera, right: Camera, distance_mm) -> np.ndarray:
    """The flat shared parameters (:class:`Shared`) at ``δ = 0`` (the normal is the model's ``normal0``)."""
    intrinsics = stacked_intrinsics(left, right) if options.free_intrinsics else None
    shared = Shared(np.zeros(2), np.asarray(float(distance_mm)), np.asarray(matrix_to_rotvec(right.R_cam_world)), np.asarray(right.t_cam_world), intrinsics)
    return np.asarray(shared.flat())


def pose_to_vector(R_world_board, t_world_board) -> np.ndarray:
    return np.concatenate([np.asarray(matrix_to_rotvec(jnp.asarray(R_world_board))), np.asarray(t_world_board)], axis=-1)


def robust_scale(options: Options, error_px: Float[ArrayLike, "*batch 2"]) -> Float[Array, "*batch 2"]:
    """Residuals whose squared norm is the robust cost ``scale² ρ(|e|² / scale²)``."""
    if options.loss == "linear":
        return error_px
    sq = jnp.sum(error_px * error_px, axis=-1) / options.loss_scale_px**2
    small = sq < 1e-12
    sq_safe = jnp.where(small, 1.0, sq)
    s = jnp.sqrt(sq_safe)
    if options.loss == "huber":
        factor = jnp.where(sq <= 1.0, 1.0, jnp.sqrt(2.0 * jnp.maximum(s, 1.0) - 1.0) / s)
    else:  # cauchy
        factor = jnp.where(small, 1.0 - sq / 4.0, jnp.sqrt(jnp.log1p(sq_safe)) / s)
    return error_px * factor[..., None]


def corner_errors(options: Options, model: Model, shared, pose, uv_px, seen):
    """Pixel errors ``(2, k, 2)`` of one view in both cameras (0 where a camera did not see it)."""
    left, right, port = unpack(options, model, shared)
    p_world = model.board_points @ rotvec_to_matrix(pose[:3]).T + pose[3:]
    # Both cameras in one vmapped projection: half the graph to compile.
    cameras = jax.tree.map(lambda a, b: jnp.stack([a, b]), left, right)

    def one(camera, observed, ok_view):
        uv, ok = project(camera, port, p_world)
        error = jnp.where(ok[:, None], uv - observed, INVALID_RESIDUAL_PX)
        return jnp.where(ok_view, error, 0.0)

    return jax.vmap(one)(cameras, uv_px, seen)


@eqx.filter_jit
def all_corner_errors(options: Options, model: Model, shared, poses, views: Views) -> Float[Array, "v 2 k 2"]:
    """:func:`corner_errors` of every view (batched)."""
    return jax.vmap(lambda pose, uv, seen: corner_errors(options, model, shared, pose, uv, seen))(poses, views.uv_px, views.seen)


def view_residuals(options: Options, model: Model, shared, pose, uv_px, seen, real, anchor):
    """Flat residual vector of one view: robust corner residuals, then the padding prior."""
    corners = robust_scale(options, corner_errors(options, model, shared, pose, uv_px, seen))
    corners = jnp.where(real, corners, 0.0).ravel()
    prior = jnp.where(real, 0.0, pose - anchor)
    return jnp.concatenate([corners, prior])


def view_jacobians(options: Options, model: Model, shared, poses, views: Views):
    """Residuals ``(v, r)`` and their blocks: ``(v, r, s)`` w.r.t. the shared parameters, ``(v, r, 6)`` w.r.t. the pose."""

    def one(pose, uv_px, seen, real, anchor):
        def f(s, p):
            value = view_residuals(options, model, s, p, uv_px, seen, real, anchor)
            return value, value

        (jac_shared, jac_pose), value = jax.jacfwd(f, argnums=(0, 1), has_aux=True)(shared, pose)
        return value, jac_shared, jac_pose

    return jax.vmap(one)(poses, *views)


@jax.custom_jvp
def _residuals(options_box, model, shared, poses, views):
    one = lambda pose, *view: view_residuals(options_box.value, model, shared, pose, *view)
    return jax.vmap(one)(poses, *views)


@_residuals.defjvp
def _residuals_jvp(primals, tangents):
    options_box, model, shared, poses, views = primals
    _, _, d_shared, d_poses, _ = tangents
    value, jac_shared, jac_pose = view_jacobians(options_box.value, model, shared, poses, views)
    d_value = jnp.einsum("vrs,s->vr", jac_shared, d_shared) + jnp.einsum("vrp,vp->vr", jac_pose, d_poses)
    return value, d_value


class _Static(eqx.Module):
    """Carries the hashable options through ``custom_jvp`` as a leafless pytree."""

    value: Options = eqx.field(static=True)


def residuals(options: Options, model: Model, shared, poses, views: Views) -> Float[Array, "v r"]:
    """All residuals, one row per view, with the block-structured JVP described in the module docstring."""
    return _residuals(_Static(options), model, shared, poses, views)


class Solution(NamedTuple):
    """Result of the joint refinement (``result`` is optimistix' status)."""

    shared: Float[ArrayLike, "s"]
    poses: Float[ArrayLike, "v 6"]
    result: optx.RESULTS
    steps: Array


@eqx.filter_jit
def refine(options: Options, model: Model, shared0, poses0, views: Views) -> Solution:
    """Levenberg-Marquardt on every parameter at once; never raises (see ``Solution.result``)."""

    def fn(y, _):
        return residuals(options, model, y[0], y[1], views)

    solver = optx.LevenbergMarquardt(rtol=1e-8, atol=1e-8, linear_solver=NORMAL_EQUATIONS)
    solution = optx.least_squares(fn, solver, (shared0, poses0), max_steps=options.max_steps, throw=False)
    shared, poses = solution.value
    return Solution(shared, poses, solution.result, solution.stats["num_steps"])


POSE_STEPS = 10  # Gauss-Newton steps of the pose search; from the paraxial start 6 reach 1e-6 px


@eqx.filter_jit
def fit_board_poses(options: Options, model: Model, shared, poses0, views: Views):
    """Refraction-aware PnP: each board pose fitted alone with the shared parameters held.

    A fixed number of damped Gauss-Newton steps (``POSE_STEPS``) rather than a
    full solver: it is the inner loop of the batched distance search, where
    one small compilation and a fixed cost matter more than a stopping test.
    Returns the poses and each view's cost (sum of squared residuals).
    """

    def one(pose0, uv_px, seen, real, anchor):
        fn = lambda pose: view_residuals(options, model, shared, pose, uv_px, seen, real, anchor)

        def step(pose, _):
            jac, value = jax.jacfwd(lambda p: (fn(p), fn(p)), has_aux=True)(pose)
            hessian = jac.T @ jac
            damping = 1e-6 * jnp.trace(hessian) * jnp.eye(6)
            return pose - jnp.linalg.solve(hessian + damping, jac.T @ value), None

        pose, _ = jax.lax.scan(step, pose0, None, length=POSE_STEPS)
        return pose, jnp.sum(fn(pose) ** 2)

    return jax.vmap(one)(poses0, *views)
