"""The covariance of everything a calibration estimated, and the rig's parameters it refers to.

**Parameters** ``θ`` (:data:`PARAMETER_NAMES`, 27): the glass normal in the
tangent-plane chart at the estimate (``normal_a, normal_b``, rad), the glass
distance (mm), the right camera's pose (rotation vector, rad; translation,
mm) and both cameras' ``fx fy cx cy`` (px) and ``k1 k2 p1 p2 k3`` - the shared
parameters of :func:`fishnb.calibration.refractive.unpack` with free
intrinsics, which maps ``θ`` to the cameras and the port.

**Two stacked problems.** In air, each camera's intrinsics ``κ`` and its
board poses are fitted to its corners (OpenCV); under water, the glass, the
stereo pose and the water boards' poses ``θ_s``, with ``κ`` held at the
in-air values.  Each problem's Gauss-Newton information is marginalised
over its board poses (:func:`marginal_information`, a Schur complement):
``I_κ`` per camera in air, ``[[I_ss, I_sκ], [I_κs, I_κκ]]`` under water.  At
the water optimum ``∇_s C(θ_s, κ) = 0``, so by the implicit-function theorem
the estimate follows the intrinsics as ``dθ_s/dκ = G = -I_ss⁻¹ I_sκ``; the
in-air and water corner noise are independent, hence

    Σ_κ = σ_air² I_κ⁻¹ (block-diagonal over the two cameras),
    Σ_ss = σ_w² I_ss⁻¹ + G Σ_κ Gᵀ,    Σ_sκ = G Σ_κ,

with ``σ²`` each problem's residual variance per scalar residual.  The first
term of ``Σ_ss`` is what corner noise under water alone gives (the whole
covariance before issue 14); the second, the error of the in-air intrinsics
carried into the glass, often dominates.  With ``--free-intrinsics`` ``κ``
is fitted under water as well, and ``Σ = σ_w² I⁻¹`` of the whole water
problem.
"""

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike
from jaxtyping import Float

from fishnb.calibration import refractive
from fishnb.geometry.camera import Camera
from fishnb.geometry.port import FlatPort, project
from fishnb.geometry.rotation import perturb_unit, rotvec_to_matrix
from fishnb.geometry.triangulate import triangulate
from fishnb.padding import padded_multiple

FULL = refractive.Options(free_intrinsics=True)
PARAMETER_NAMES = FULL.shared_names()
BLOCKS = refractive.Shared.slices(FULL)  # where each parameter block lies in θ
N_SHARED = BLOCKS.intrinsics.start  # the glass and the stereo pose; the intrinsics follow
N_INTRINSICS = len(refractive.INTRINSIC_NAMES)


# ---------------------------------------------------------------- the rig's parameters


class RigModel(eqx.Module):
    """A rig as a function of ``θ``: the refractive model (chart centred on the left port's normal) and the right
    camera's port at ``θ``'s nominal values (the left one, unless that camera has a port of its own).

    ``θ`` has one glass: a right port of its own moves with it, turned by the
    same ``δ`` and shifted by the same change of distance (one tank wall,
    measured separately for each camera).
    """

    model: refractive.Model
    right_port: FlatPort
    distance: Float[ArrayLike, ""]  # of the left port, at which the right port is ``right_port``


def rig_model(rig) -> RigModel:
    """The :class:`RigModel` of a rig, with the normal's chart centred on its normal (so ``δ = 0`` is the rig)."""
    port = rig.port
    model = refractive.Model(rig.left, rig.right, port.normal, port.thickness, port.n_air, port.n_glass, port.n_water, jnp.zeros((1, 3)))
    return RigModel(model, port if rig.port_right is None else rig.port_right, port.distance)


def rig_parameters(rig) -> np.ndarray:
    """``θ`` (27,) of a rig: ``δ = 0``, its glass distance, right camera pose and both cameras' intrinsics."""
    return refractive.pack(FULL, rig.left, rig.right, float(rig.port.distance))


def views_at(rig_model: RigModel, theta) -> tuple:
    """``(left, port, right, port)`` of the rig with parameters ``θ`` (the argument order of :func:`fishnb.geometry.triangulate`)."""
    left, right, port = refractive.unpack(FULL, rig_model.model, theta)
    own, p = rig_model.right_port, refractive.Shared.unflatten(FULL, theta)
    offset = own.distance - rig_model.distance  # 0 for a shared port, which the right camera then sees exactly as the left
    right_port = FlatPort(perturb_unit(own.normal, p.normal), p.distance + offset, own.thickness, own.n_air, own.n_glass, own.n_water)
    return left, port, right, right_port


def point_at(model: RigModel, theta, uv_left, uv_right) -> tuple:
    """The triangulated point ``(3,)`` of one pixel pair through the rig with parameters ``θ``, and whether it is valid
    (the ``point_fn`` of :func:`fishnb.geometry.uncertainty.point_jacobians`, with ``model`` bound)."""
    result = triangulate(*views_at(model, theta), uv_left, uv_right)
    return result.p_world, result.valid


def full_covariance(covariance) -> np.ndarray:
    """A (9, 9) covariance of the glass and stereo pose only, or a (27, 27) one, as the (27, 27) over :data:`PARAMETER_NAMES`."""
    covariance = np.asarray(covariance, float)
    return embed(refractive.SHARED_NAMES, covariance) if covariance.shape == (N_SHARED, N_SHARED) else covariance


def embed(names, covariance) -> np.ndarray:
    """A covariance over some of the parameters, as the (27, 27) one over :data:`PARAMETER_NAMES` (zero elsewhere)."""
    index = [PARAMETER_NAMES.index(name) for name in names]
    out = np.zeros((len(PARAMETER_NAMES),) * 2)
    out[np.ix_(index, index)] = np.asarray(covariance, float)
    return out


def rig_covariance(rig) -> np.ndarray | None:
    """The (27, 27) covariance of a rig's calibration report (``rig.extra["calibration"]``), None without one.

    Reports written before the in-air intrinsics were counted hold the glass
    and stereo pose only; their other entries are zero.
    """
    if getattr(rig, "port", None) is None:  # a rig in air, or a DLT rig: not a fishnb calibration
        return None
    uncertainty = rig.extra.get("calibration", {}).get("uncertainty")
    if not uncertainty or "covariance" not in uncertainty:
        return None
    return embed(uncertainty["names"], uncertainty["covariance"])


# ---------------------------------------------------------------- information of a least-squares problem


def marginal_information(jac_shared: np.ndarray, jac_pose: np.ndarray) -> np.ndarray:
    """``Σ_v A_v - B_v D_v⁻¹ B_vᵀ``: the information ``(s, s)`` about the shared parameters with every view's pose marginalised.

    ``jac_shared (v, r, s)`` and ``jac_pose (v, r, 6)`` are each view's
    residual Jacobians; ``A = J_sᵀ J_s``, ``B = J_sᵀ J_p``, ``D = J_pᵀ J_p``.
    """
    A = np.einsum("vrs,vrt->st", jac_shared, jac_shared)
    B = np.einsum("vrs,vrp->vsp", jac_shared, jac_pose)
    D = np.einsum("vrp,vrq->vpq", jac_pose, jac_pose)
    return A - np.einsum("vsp,vpq,vtq->st", B, np.linalg.inv(D), B)


def residual_variance(residuals: np.ndarray, n_parameters: int) -> tuple[float, int]:
    """``σ² = Σ r² / (m - n)`` per scalar residual, and the degrees of freedom ``m - n`` (at least 1)."""
    dof = max(residuals.size - n_parameters, 1)
    return float(np.sum(residuals**2) / dof), dof


def water_information(model: refractive.Model, shared, poses, views: refractive.Views) -> tuple[np.ndarray, float, int]:
    """Information ``(27, 27)`` of the water problem about ``θ`` (poses marginalised), ``σ_w²`` (px²) and the degrees of freedom.

    Evaluated with every intrinsic free (``shared`` is the 9 or 27 fitted
    parameters); the residuals are those of the problem as it was fitted.
    """
    real = np.asarray(views.real)
    shared = jnp.asarray(shared)
    n_fitted = shared.shape[0]
    if n_fitted == N_SHARED:  # intrinsics held at the in-air values: evaluated free, at those values
        held = refractive.Shared.unflatten(refractive.Options(), shared)
        shared = held._replace(intrinsics=jnp.asarray(refractive.stacked_intrinsics(model.left, model.right))).flat()
    values, jac_shared, jac_pose = (np.asarray(a)[real] for a in _view_jacobians(FULL, model, shared, poses, views))
    seen = np.asarray(views.seen)[real]
    n_residuals = int(seen.sum()) * model.board_points.shape[0] * 2
    dof = max(n_residuals - n_fitted - 6 * int(real.sum()), 1)
    return marginal_information(jac_shared, jac_pose), float(np.sum(values**2) / dof), dof


_view_jacobians = eqx.filter_jit(refractive.view_jacobians)


# ---------------------------------------------------------------- in air


@eqx.filter_jit
def _in_air_jacobians(template: Camera, intrinsics, poses, uv_px, board_points):
    """Residuals ``(v, r)`` of one camera's in-air views and their Jacobians ``(v, r, 9)`` and ``(v, r, 6)``."""

    def residuals(kappa, pose, observed):
        camera = refractive.camera_with_intrinsics(template, kappa, jnp.eye(3), jnp.zeros(3), max(template.n_dist, 5))
        p_cam = board_points @ rotvec_to_matrix(pose[:3]).T + pose[3:]
        uv, _ = project(camera, None, p_cam)
        return (uv - observed).ravel()

    def one(pose, observed):
        value = residuals(intrinsics, pose, observed)
        jac_kappa, jac_pose = jax.jacfwd(residuals, argnums=(0, 1))(intrinsics, pose, observed)
        return value, jac_kappa, jac_pose

    return jax.vmap(one)(poses, uv_px)


class InAirCovariance(NamedTuple):
    """Covariance ``(9, 9)`` of one camera's ``fx fy cx cy k1 k2 p1 p2 k3`` from its in-air views, and ``σ_air²`` (px²)."""

    covariance: np.ndarray
    sigma2_px2: float


def in_air_covariance(camera: Camera, uv_px: np.ndarray, poses: np.ndarray, board_points: np.ndarray) -> InAirCovariance:
    """``σ_air² I_κ⁻¹`` of a camera calibrated in air from corners ``(v, k, 2)`` and board poses ``(v, 6)`` (board -> camera).

    Views are padded to a multiple of ``refractive.VIEW_BUCKET`` so that one
    compilation serves every session of similar size.
    """
    n = len(uv_px)
    total = padded_multiple(n, refractive.VIEW_BUCKET)
    pad = lambda a: np.concatenate([a, np.repeat(a[:1], total - n, axis=0)])
    intrinsics = jnp.asarray(refractive.stacked_intrinsics(camera)[0])
    values, jac_kappa, jac_pose = (np.asarray(a)[:n] for a in _in_air_jacobians(camera, intrinsics, jnp.asarray(pad(poses)), jnp.asarray(pad(uv_px)), jnp.asarray(board_points)))
    sigma2, _ = residual_variance(values, N_INTRINSICS + 6 * n)
    return InAirCovariance(sigma2 * _inverse(marginal_information(jac_kappa, jac_pose)), sigma2)


def _inverse(information: np.ndarray) -> np.ndarray:
    """Inverse of a symmetric information matrix, scaled to a unit diagonal first (its parameters differ by 1e8 in scale)."""
    scale = np.sqrt(np.clip(np.diag(information), 1e-300, None))
    return np.linalg.pinv(information / np.outer(scale, scale), rcond=1e-14, hermitian=True) / np.outer(scale, scale)


# ---------------------------------------------------------------- the two problems together


class CalibrationCovariance(NamedTuple):
    """The joint covariance ``(27, 27)`` over :data:`PARAMETER_NAMES` and its two sources.

    ``water_corners``: what corner noise under water alone gives (intrinsics
    exact); ``in_air_intrinsics``: what the in-air intrinsics' errors add.
    They sum to ``covariance``.
    """

    covariance: np.ndarray
    water_corners: np.ndarray
    in_air_intrinsics: np.ndarray


def stacked_covariance(information: np.ndarray, sigma2_water: float, intrinsics_covariance: np.ndarray | None, free_intrinsics: bool) -> CalibrationCovariance:
    """The covariance of the stacked problems (module docstring) from the water information ``(27, 27)``.

    ``intrinsics_covariance (18, 18)`` is ``Σ_κ`` (left camera, then right);
    None treats the intrinsics as exact.  With ``free_intrinsics`` the water
    problem fitted them too and its own inverse is the answer.
    """
    size = len(PARAMETER_NAMES)
    if free_intrinsics:
        covariance = sigma2_water * _inverse(information)
        return CalibrationCovariance(covariance, covariance, np.zeros((size, size)))
    s = slice(0, N_SHARED)
    conditional = np.zeros((size, size))
    inverse_ss = _inverse(information[s, s])
    conditional[s, s] = sigma2_water * inverse_ss
    added = np.zeros((size, size))
    if intrinsics_covariance is not None:
        gain = np.vstack([-inverse_ss @ information[s, N_SHARED:], np.eye(size - N_SHARED)])  # d(θ_s, κ)/dκ
        added = gain @ np.asarray(intrinsics_covariance) @ gain.T
    return CalibrationCovariance(conditional + added, conditional, added)


def intrinsics_covariance(air, board_points: np.ndarray) -> tuple[np.ndarray, dict]:
    """``Σ_κ (18, 18)`` of an :class:`fishnb.calibration.pinhole.InAirCalibration` (left, then right) and ``σ_air`` (px) per camera."""
    parts = {side: in_air_covariance(getattr(air.rig, side), air.board_views[side].uv_px, air.board_views[side].poses, board_points) for side in ("left", "right")}
    out = np.zeros((2 * N_INTRINSICS,) * 2)
    out[:N_INTRINSICS, :N_INTRINSICS], out[N_INTRINSICS:, N_INTRINSICS:] = parts["left"].covariance, parts["right"].covariance
    return out, {side: float(np.sqrt(part.sigma2_px2)) for side, part in parts.items()}
