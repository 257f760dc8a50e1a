"""What calibration errors do to fish lengths, across the tank.

Two questions a scientist asks of a calibration:

* *How precise is a length?*  The calibration's covariance ``Σ`` (of the
  normal, glass distance, stereo pose and intrinsics,
  :mod:`fishnb.calibration.covariance`) propagates to a length ``L``
  measured at a given place as ``σ_L² = g Σ gᵀ`` with ``g = ∂L/∂θ``: the two
  end points' pixels are held and re-triangulated through the rig of
  parameters ``θ``, and JAX differentiates through the triangulation
  (:mod:`fishnb.geometry.uncertainty`).  Keypoint noise of ``σ`` px adds
  its own part; :func:`error_budget` sets the two side by side over depth.
* *How wrong is a length if the calibration is off?*  The pixels of a fish
  of known length are projected with the true rig and triangulated with a
  wrong one (glass distance off by X mm, normal off by Y°, the wrong water
  index); the difference is the bias, in mm and per cent, over a grid of
  depths and lateral positions.

The water index comes from Quan and Fry (1995, Applied Optics 34, 3477),
an empirical fit in temperature (0-30 °C), salinity (0-35 ‰) and wavelength
(400-700 nm): fresh water at 20 °C is 1.3330, sea water (35 ‰) 1.3394.
"""

from functools import partial

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from fishnb.calibration.covariance import BLOCKS, RigModel, full_covariance, point_at, rig_model, rig_parameters, views_at
from fishnb.geometry import uncertainty as propagation
from fishnb.geometry.port import FlatPort
from fishnb.geometry.rotation import perturb_unit
from fishnb.geometry.triangulate import triangulate
from fishnb.padding import padded_multiple
from fishnb.rig import StereoRig

# The parameters of the calibration covariance in three groups, for an error budget.
PARAMETER_GROUPS = {
    "glass (normal, distance)": slice(BLOCKS.normal.start, BLOCKS.distance.stop),
    "stereo pose": slice(BLOCKS.right_rotation.start, BLOCKS.right_translation.stop),
    "intrinsics": BLOCKS.intrinsics,
}


def water_index(temperature_c: float = 20.0, salinity_psu: float = 0.0, wavelength_nm: float = 589.0) -> float:
    """Refractive index of (sea) water, Quan and Fry (1995)."""
    t, s, w = temperature_c, salinity_psu, wavelength_nm
    return (
        1.31405 + (1.779e-4 - 1.05e-6 * t + 1.6e-8 * t * t) * s - 2.02e-6 * t * t
        + (15.868 + 0.01155 * s - 0.00423 * t) / w - 4382.0 / w**2 + 1.1455e6 / w**3
    )


def perturbed_rig(rig: StereoRig, distance_error_mm: float = 0.0, normal_error_deg: float = 0.0, normal_azimuth_deg: float = 0.0, n_water=None) -> StereoRig:
    """The rig with its glass distance off by ``distance_error_mm``, its normal tilted by ``normal_error_deg``
    (towards ``normal_azimuth_deg`` in the glass plane) and, optionally, another water index.

    A right camera with a port of its own gets the same errors on its port.
    """
    azimuth = np.deg2rad(normal_azimuth_deg)
    delta = np.deg2rad(normal_error_deg) * jnp.array([np.cos(azimuth), np.sin(azimuth)])

    def perturbed(port):
        if port is None:  # a camera in air: no glass to be wrong about
            return None
        water = port.n_water if n_water is None else jnp.asarray(n_water, dtype=float)
        return FlatPort(perturb_unit(port.normal, delta), port.distance + distance_error_mm, port.thickness, port.n_air, port.n_glass, water)

    return StereoRig(rig.left, rig.right, perturbed(rig.port_left), perturbed(rig.port_right), rig.extra)


def fish_grid(rig: StereoRig, depths_mm, lateral, fish_length_mm: float, direction=(1.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Fish end points ``(d, l, 2, 3)`` centred at each depth behind the (left camera's) glass and lateral position.

    ``lateral`` are fractions of the distance from the cameras along the
    image rows (±0.4 spans most of the shared field of view), from the point
    in front of the middle of the baseline; the fish lies along
    ``direction`` (world frame: ``(1, 0, 0)`` side-on along the rows,
    ``(0, 0, 1)`` swimming away from the cameras).  Also returns whether both
    ends are seen by both cameras.
    """
    port = rig.port
    normal = np.asarray(port.normal)
    direction = np.asarray(direction, float) / np.linalg.norm(direction)
    rows = np.array([1.0, 0.0, 0.0]) - normal[0] * normal
    rows /= np.linalg.norm(rows)
    depths = np.asarray(depths_mm, float)[:, None, None]
    lateral = np.asarray(lateral, float)[None, :, None]
    glass = float(port.distance + port.thickness)
    centre = np.array([rig.baseline_mm / 2, 0.0, 0.0]) + (glass + depths) * (normal + lateral * rows)
    ends = centre[..., None, :] + np.array([-0.5, 0.5])[:, None] * fish_length_mm * direction
    uv_l, uv_r, ok_l, ok_r = (np.asarray(a) for a in rig.project(ends))
    seen = ok_l & ok_r
    for uv, camera in ((uv_l, rig.left), (uv_r, rig.right)):
        width, height = camera.size
        seen &= (uv[..., 0] >= 0) & (uv[..., 0] <= width - 1) & (uv[..., 1] >= 0) & (uv[..., 1] <= height - 1)
    return ends, seen.all(axis=-1)


@eqx.filter_jit
def _lengths(rig_used: StereoRig, uv_left, uv_right):
    points = triangulate(rig_used.left, rig_used.port_left, rig_used.right, rig_used.port_right, uv_left, uv_right).p_world
    return jnp.linalg.norm(points[..., 0, :] - points[..., 1, :], axis=-1)


def length_bias(rig_true: StereoRig, rig_used: StereoRig, ends_world: np.ndarray) -> np.ndarray:
    """Length measured with ``rig_used`` minus the true length, for end points ``(..., 2, 3)`` (mm)."""
    uv_left, uv_right, _, _ = rig_true.project(ends_world)
    true = np.linalg.norm(ends_world[..., 0, :] - ends_world[..., 1, :], axis=-1)
    return np.asarray(_lengths(rig_used.geometry(), uv_left, uv_right)) - true


class BiasGrid:
    """Fish of known length over depth × lateral position (:func:`fish_grid`), projected once through the true rig.

    :meth:`bias_map` triangulates those pixels with a rig that is off by some
    errors, so each set of errors costs one triangulation (a widget moves them).
    """

    def __init__(self, rig: StereoRig, depths_mm, lateral, fish_length_mm=60.0, direction=(1.0, 0.0, 0.0)):
        ends, self.seen = fish_grid(rig, depths_mm, lateral, fish_length_mm, direction)
        self.uv_left, self.uv_right, _, _ = rig.project(ends)
        self.true_mm = np.linalg.norm(ends[..., 0, :] - ends[..., 1, :], axis=-1)
        self.rig, self.depth_mm, self.lateral, self.fish_length_mm = rig, np.asarray(depths_mm), np.asarray(lateral), fish_length_mm

    def bias_map(self, **errors) -> dict:
        """Length bias (mm and %) for the errors of :func:`perturbed_rig`; NaN where the fish is not seen in both images."""
        measured = np.asarray(_lengths(perturbed_rig(self.rig, **errors).geometry(), self.uv_left, self.uv_right))
        bias = np.where(self.seen, measured - self.true_mm, np.nan)
        return {"depth_mm": self.depth_mm, "lateral": self.lateral, "bias_mm": bias, "bias_pct": 100 * bias / self.fish_length_mm, "errors": errors}


def bias_map(rig: StereoRig, depths_mm, lateral, fish_length_mm=60.0, direction=(1.0, 0.0, 0.0), **errors) -> dict:
    """Length bias (mm and %) over depth × lateral position for the errors of :func:`perturbed_rig` (:class:`BiasGrid`).

    Places where the fish is not seen in both images are NaN.
    """
    return BiasGrid(rig, depths_mm, lateral, fish_length_mm, direction).bias_map(**errors)


def bias_vs_depth(rig: StereoRig, depths_mm, scenarios: dict, fish_length_mm=60.0, direction=(1.0, 0.0, 0.0)) -> dict:
    """Length bias (%) against depth at the centre of the view, for named sets of :func:`perturbed_rig` errors."""
    return {name: bias_map(rig, depths_mm, [0.0], fish_length_mm, direction, **errors)["bias_pct"][:, 0] for name, errors in scenarios.items()}


# Fish per call of the compiled Jacobians: one compilation (tens of seconds on two cores) serves every grid size.
JACOBIAN_CHUNK = 128


@eqx.filter_jit
def _chunk_jacobians(model: RigModel, theta, uv_left, uv_right):
    point = partial(point_at, model)
    return tuple(propagation.point_jacobians(point, theta, uv_left[:, end], uv_right[:, end]) for end in (0, 1))


def _end_jacobians(model: RigModel, theta, uv_left: np.ndarray, uv_right: np.ndarray):
    """:class:`fishnb.geometry.uncertainty.PointJacobians` of both ends of fish ``(n, 2, 2)`` pixels.

    Computed in chunks of :data:`JACOBIAN_CHUNK` fish, the last one filled up
    with copies of its last fish, so that the shape never changes.
    """
    n = len(uv_left)
    size = padded_multiple(n, JACOBIAN_CHUNK)
    fill = np.minimum(np.arange(size), max(n - 1, 0))
    left, right = (np.asarray(uv, float)[fill] if n else np.zeros((size, 2, 2)) for uv in (uv_left, uv_right))
    chunks = [_chunk_jacobians(model, theta, left[i:i + JACOBIAN_CHUNK], right[i:i + JACOBIAN_CHUNK]) for i in range(0, size, JACOBIAN_CHUNK)]
    return tuple(propagation.PointJacobians(*(np.concatenate([np.asarray(chunk[end][k]) for chunk in chunks])[:n] for k in range(4)))
                 for end in (0, 1))


def length_variances(rig: StereoRig, covariance, ends_world: np.ndarray, keypoint_sd_px: float = 0.0) -> dict:
    """Variance (mm²) of lengths between end points ``(..., 2, 3)``: ``keypoints`` (pixel noise of ``keypoint_sd_px`` per axis),
    ``calibration`` (``covariance``, 9 x 9 or 27 x 27, chart centred on ``rig``'s normal), and the calibration's
    :data:`PARAMETER_GROUPS` each alone."""
    sigma = full_covariance(covariance)
    uv_left, uv_right = (np.asarray(uv).reshape(-1, 2, 2) for uv in rig.project(ends_world)[:2])
    a, b = _end_jacobians(rig_model(rig), jnp.asarray(rig_parameters(rig)), uv_left, uv_right)
    variances = np.broadcast_to(np.asarray(propagation.pixel_variances(keypoint_sd_px, keypoint_sd_px)), (len(uv_left), 4))
    parts = propagation.length_variance(a, b, variances, variances, sigma)
    g = np.asarray(propagation.length_gradient(a, b))
    shape = ends_world.shape[:-2]
    out = {"keypoints": np.asarray(parts.keypoints_mm2).reshape(shape), "calibration": np.asarray(parts.rig_mm2).reshape(shape)}
    for name, block in PARAMETER_GROUPS.items():
        out[name] = np.einsum("np,pq,nq->n", g[:, block], sigma[block, block], g[:, block]).reshape(shape)
    return out


def length_standard_error(rig: StereoRig, covariance: np.ndarray, ends_world: np.ndarray) -> np.ndarray:
    """Standard error (mm) of lengths between end points ``(..., 2, 3)`` from the calibration covariance alone (see :func:`length_variances`)."""
    return np.sqrt(length_variances(rig, covariance, ends_world)["calibration"])


def error_budget(rig: StereoRig, covariance, depths_mm, keypoint_sd_px: float = 1.0, fish_length_mm: float = 60.0,
                 lateral=(0.0,), direction=(1.0, 0.0, 0.0), calibration_scale: float = 1.0) -> dict:
    """Where a length's error comes from, against depth behind the glass: standard errors (mm) of ``total``,
    ``keypoints``, ``calibration`` and each of :data:`PARAMETER_GROUPS` alone, RMS over the ``lateral`` positions
    (:func:`fish_grid`; default: the centre of the shared view) where both cameras see the whole fish (NaN elsewhere).

    ``calibration_scale`` multiplies the covariance (e.g. ``n0 / n`` for ``n``
    instead of ``n0`` calibration shots, whose information adds up).
    """
    ends, seen = fish_grid(rig, depths_mm, lateral, fish_length_mm, direction)
    parts = length_variances(rig, calibration_scale * full_covariance(covariance), ends, keypoint_sd_px)
    count = seen.sum(axis=1)
    rms = lambda variance: np.where(count > 0, np.sqrt(np.where(seen, variance, 0.0).sum(axis=1) / np.maximum(count, 1)), np.nan)
    return _budget(depths_mm, keypoint_sd_px, fish_length_mm, calibration_scale, {name: rms(variance) for name, variance in parts.items()})


def rescaled_error_budget(budget: dict, keypoint_sd_px: float, calibration_scale: float) -> dict:
    """An :func:`error_budget` at another keypoint noise and calibration scale, without propagating again.

    Both variances propagate linearly: the keypoints' grows with ``σ²``, the
    calibration's (and each group's) with the covariance's scale, so their
    standard errors scale by ``σ / σ₀`` and ``√(scale / scale₀)``.  Needs the
    ``budget``'s own ``σ₀ > 0``.
    """
    factor = np.sqrt(calibration_scale / budget["calibration_scale"])
    std = {name: values * factor for name, values in budget["std_mm"].items() if name != "total"}
    std["keypoints"] = budget["std_mm"]["keypoints"] * (keypoint_sd_px / budget["keypoint_sd_px"])
    return _budget(budget["depth_mm"], keypoint_sd_px, budget["fish_length_mm"], calibration_scale, std)


def _budget(depths_mm, keypoint_sd_px, fish_length_mm, calibration_scale, std_mm: dict) -> dict:
    """The :func:`error_budget` dict of standard errors by source; keypoints and calibration add in quadrature to ``total``."""
    std_mm = {**std_mm, "total": np.sqrt(std_mm["keypoints"] ** 2 + std_mm["calibration"] ** 2)}
    return {"depth_mm": np.asarray(depths_mm, float), "keypoint_sd_px": keypoint_sd_px, "fish_length_mm": fish_length_mm,
            "calibration_scale": calibration_scale, "std_mm": std_mm}


def standard_error_map(rig: StereoRig, covariance, depths_mm, lateral, fish_length_mm=60.0, direction=(1.0, 0.0, 0.0)) -> dict:
    """:func:`length_standard_error` over depth × lateral position (NaN where the fish is not seen)."""
    ends, seen = fish_grid(rig, depths_mm, lateral, fish_length_mm, direction)
    se = np.where(seen, length_standard_error(rig, covariance, ends), np.nan)
    return {"depth_mm": np.asarray(depths_mm), "lateral": np.asarray(lateral), "std_mm": se, "std_pct": 100 * se / fish_length_mm}


def sample_rigs(rig: StereoRig, covariance, n: int, rng: np.random.Generator) -> list[StereoRig]:
    """Rigs drawn from the calibration's Gaussian uncertainty (9 x 9 or 27 x 27; for Monte-Carlo checks of the propagation)."""
    model = rig_model(rig)
    draws = rng.multivariate_normal(rig_parameters(rig), full_covariance(covariance), size=n)
    out = []
    for theta in draws:
        left, port_left, right, port_right = views_at(model, jnp.asarray(theta))
        out.append(StereoRig(left, right, port_left, port_right, rig.extra))
    return out


__all__ = [
    "BiasGrid",
    "bias_map",
    "bias_vs_depth",
    "error_budget",
    "fish_grid",
    "length_bias",
    "length_standard_error",
    "length_variances",
    "perturbed_rig",
    "rescaled_error_budget",
    "rig_model",
    "sample_rigs",
    "standard_error_map",
    "water_index",
]
