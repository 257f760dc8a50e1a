"""Refraction-ignorant baselines: what a plain pinhole model measures through glass.

Two baselines, as people use them:

* the in-air calibration used as if there were no glass (``port=None`` in
  :func:`fishnb.geometry.triangulate.triangulate`);
* a pinhole "calibrated under water": focal length, principal point,
  distortion and pose fitted to the refractive camera over the working
  volume, which is what an OpenCV calibration with a submerged board gives.
  A flat port is not a pinhole, so a residual error remains that grows
  towards the image corners and away from the calibrated depths.
"""

import equinox as eqx
import jax.numpy as jnp
import optimistix as optx
from jaxtyping import Array, Float

from fishnb.geometry.camera import Camera, project_in_air
from fishnb.geometry.port import FlatPort, backproject
from fishnb.geometry.rotation import matrix_to_rotvec, rotvec_to_matrix

# The working volume a pinhole is fitted (and compared) over: depths behind the glass, as the synthetic fish swim.
FIT_DEPTH_RANGE_MM = (40.0, 400.0)


def working_volume_points(
    camera: Camera, port: FlatPort, depth_range_mm=FIT_DEPTH_RANGE_MM, n_pixels=(16, 13), n_depths: int = 6
) -> tuple[Float[Array, "m 3"], Float[Array, "m 2"], Array]:
    """Water points on a pixel grid at several depths behind the glass, their exact pixels and a validity mask."""
    width, height = camera.size
    u, v = jnp.meshgrid(jnp.linspace(0, width - 1, n_pixels[0]), jnp.linspace(0, height - 1, n_pixels[1]))
    uv = jnp.stack([u.ravel(), v.ravel()], -1)
    ray = backproject(camera, port, uv)
    depths = jnp.linspace(*depth_range_mm, n_depths)
    along = depths[:, None] / (ray.direction @ port.normal)[None, :]
    p_world = ray.origin[None] + along[..., None] * ray.direction[None]
    valid = jnp.broadcast_to(ray.valid, along.shape).ravel()
    return p_world.reshape(-1, 3), jnp.broadcast_to(uv, (n_depths, *uv.shape)).reshape(-1, 2), valid


def _camera_from_params(params, template: Camera) -> Camera:
    fx, fy, cx, cy = params[:4]
    K = jnp.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    dist = jnp.zeros(14).at[:5].set(params[4:9])
    return Camera(K, dist, rotvec_to_matrix(params[9:12]), params[12:15], template.size, 5)


class PinholeFit(eqx.Module):
    """The fitted pinhole camera and how its fit ended (``result``: optimistix' status; ``steps`` taken)."""

    camera: Camera
    result: optx.RESULTS
    steps: Array

    @property
    def converged(self) -> bool:
        return bool(self.result == optx.RESULTS.successful)


@eqx.filter_jit
def fit_underwater_pinhole(
    camera: Camera, port: FlatPort, depth_range_mm=FIT_DEPTH_RANGE_MM, max_steps: int = 200
) -> PinholeFit:
    """Best pinhole camera (5 distortion terms) for the refractive ``camera`` + ``port`` over a volume.

    Minimises the pixel error over :func:`working_volume_points` with
    Levenberg-Marquardt, starting from the in-air camera with its focal
    length scaled by ``n_water / n_air`` (the paraxial effect of the port).
    Never raises: a fit that did not converge says so in ``result``.
    """
    p_world, uv, valid = working_volume_points(camera, port, depth_range_mm)
    p_world = jnp.where(valid[:, None], p_world, p_world[0])
    scale = port.n_water / port.n_air
    K = camera.K
    start = jnp.concatenate(
        [
            jnp.array([K[0, 0] * scale, K[1, 1] * scale, K[0, 2], K[1, 2]]),
            camera.dist[:5],
            matrix_to_rotvec(camera.R_cam_world),
            camera.t_cam_world,
        ]
    )

    def residuals(params, _):
        predicted, _ = project_in_air(_camera_from_params(params, camera), p_world)
        return jnp.where(valid[:, None], predicted - uv, 0.0).ravel()

    solution = optx.least_squares(
        residuals, optx.LevenbergMarquardt(rtol=1e-10, atol=1e-10), start, max_steps=max_steps, throw=False
    )
    return PinholeFit(_camera_from_params(solution.value, camera), solution.result, solution.stats["num_steps"])
