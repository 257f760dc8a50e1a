"""Starting values for the refractive refinement, without a guess from the user.

1. Pinhole PnP (``cv2.solvePnP``, IPPE for planar boards) with the in-air
   intrinsics gives each board's *apparent* pose: through a flat port a
   point at water depth ``h_w`` appears, paraxially, at the same place
   across the normal but at depth ``h_air + t n_air/n_glass + h_w n_air/n_water``.
2. For a candidate glass distance the apparent corners are pushed back to
   their paraxial true depth along the normal and a rigid board is fitted
   to them (Kabsch): a starting pose that is right to a few per cent.
3. Refraction-aware PnP (:func:`fishnb.calibration.refractive.fit_board_poses`)
   fits up to eight boards of varied depth exactly for each candidate
   distance on a log-spaced grid, all candidates and boards in one batched
   solve; the candidate with the smallest total cost is the start, where
   every board is fitted again to start the joint refinement.  Paraxially the
   distance is not observable at all (a shift of the port is a shift of
   every board); the grid search reads it from the non-paraxial bending of
   the board's rows at the image borders, which is what makes the joint fit
   converge from no guess.

The normal starts on the left camera's optical axis, the usual mounting (the
paper's cameras face the glass); the joint fit then turns it.
"""

import dataclasses

import cv2
import jax
import jax.numpy as jnp
import numpy as np

from fishnb.calibration import refractive
from fishnb.rig import StereoRig

N_CANDIDATES = 12
SEARCH_VIEWS = 8


def rigid_fit(p_board: np.ndarray, p_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rotation and translation with ``p_world ≈ R p_board + t`` (Kabsch's method)."""
    centre_b, centre_w = p_board.mean(0), p_world.mean(0)
    u, _, vt = np.linalg.svd((p_world - centre_w).T @ (p_board - centre_b))
    sign = np.sign(np.linalg.det(u @ vt))
    R = u @ np.diag([1.0, 1.0, sign]) @ vt
    return R, centre_w - R @ centre_b


def apparent_corners(rig_air: StereoRig, board_points: np.ndarray, uv_px: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """Pinhole-PnP corner positions ``(v, 2, k, 3)`` in the world frame, per view and camera (NaN where unseen)."""
    out = np.full((*uv_px.shape[:3], 3), np.nan)
    for c, camera in enumerate((rig_air.left, rig_air.right)):
        K = np.asarray(camera.K)
        dist = np.asarray(camera.dist_coefficients())
        R_cw, t_cw = np.asarray(camera.R_cam_world), np.asarray(camera.t_cam_world)
        for v in np.flatnonzero(seen[:, c]):
            ok, rvec, tvec = cv2.solvePnP(board_points, uv_px[v, c], K, dist, flags=cv2.SOLVEPNP_IPPE)
            if ok:
                p_cam = board_points @ cv2.Rodrigues(rvec)[0].T + tvec.ravel()
                out[v, c] = (p_cam - t_cw) @ R_cw  # R^T (p - t)
    return out


def paraxial_poses(rig_air: StereoRig, apparent: np.ndarray, board_points: np.ndarray, normal, distance_mm, thickness_mm, n_air, n_glass, n_water) -> np.ndarray:
    """Board pose vectors ``(v, 6)`` from apparent corners, undoing the port's paraxial depth compression."""
    normal = np.asarray(normal, float)
    poses = np.zeros((apparent.shape[0], 6))
    for v in range(apparent.shape[0]):
        c = 0 if np.isfinite(apparent[v, 0]).all() else 1
        centre = np.asarray((rig_air.left, rig_air.right)[c].centre_world)
        h_air = distance_mm - normal @ centre
        depth = (apparent[v, c] - centre) @ normal  # apparent, from the camera
        glass_apparent = h_air + thickness_mm * n_air / n_glass
        true_depth = np.where(depth > glass_apparent, h_air + thickness_mm + (depth - glass_apparent) * n_water / n_air, depth)
        points = apparent[v, c] + (true_depth - depth)[:, None] * normal
        poses[v] = refractive.pose_to_vector(*rigid_fit(board_points, points))
    return poses


def distance_candidates(rig_air: StereoRig, apparent: np.ndarray, normal, thickness_mm, n: int = N_CANDIDATES) -> np.ndarray:
    """Log-spaced glass distances between 1 mm in front of the farther camera and the nearest board."""
    normal = np.asarray(normal, float)
    centres = np.stack([np.asarray(rig_air.left.centre_world), np.asarray(rig_air.right.centre_world)])
    lowest = max(float(np.max(centres @ normal)), 0.0) + 1.0
    nearest = float(np.nanmin(apparent @ normal)) - thickness_mm
    highest = max(0.9 * nearest, 2.0 * lowest)
    return np.geomspace(lowest, highest, n)


def search_views(apparent: np.ndarray, normal, n: int = SEARCH_VIEWS) -> np.ndarray:
    """Indices of at most ``n`` views spread evenly over the apparent board depths."""
    depth = np.nanmean(apparent @ np.asarray(normal, float), axis=(1, 2))
    order = np.argsort(depth)
    return order[np.unique(np.round(np.linspace(0, len(order) - 1, min(n, len(order)))).astype(int))]


def search_distance(options, model, rig_air, uv_px, seen, apparent, candidates) -> tuple[float, np.ndarray]:
    """The candidate distance with the smallest total refraction-aware PnP cost, and every candidate's cost.

    Only :func:`search_views` take part: the search needs depth variety,
    not every board, and a fixed batch of ``SEARCH_VIEWS`` compiles once.
    """
    subset = search_views(apparent, model.normal0)
    board_points = np.asarray(model.board_points)
    indices = [float(model.thickness), float(model.n_air), float(model.n_glass), float(model.n_water)]
    views = refractive.pad_views(uv_px[subset], seen[subset], np.zeros((len(subset), 6)), total=SEARCH_VIEWS)
    starts, shared = [], []
    for d in candidates:
        poses = paraxial_poses(rig_air, apparent[subset], board_points, model.normal0, d, *indices)
        starts.append(refractive.pad_poses(poses, SEARCH_VIEWS))
        shared.append(refractive.pack(options, rig_air.left, rig_air.right, d))
    # Plain least squares: the search starts from the paraxial poses, where a
    # robust loss would only slow the Gauss-Newton steps down.
    linear = dataclasses.replace(options, loss="linear")
    fit = jax.vmap(lambda s, p: refractive.fit_board_poses(linear, model, s, p, views))
    _, costs = fit(jnp.asarray(np.array(shared)), jnp.asarray(np.array(starts)))
    total = np.asarray(costs)[:, np.asarray(views.real)].sum(axis=1)
    total = np.where(np.isfinite(total), total, np.inf)
    return float(candidates[int(np.argmin(total))]), total


def start_poses(options, model, rig_air, uv_px, seen, apparent, distance_mm) -> tuple[refractive.Views, np.ndarray]:
    """Padded views and every board's refraction-aware PnP pose for a glass distance (the normal is ``normal0``)."""
    indices = [float(model.thickness), float(model.n_air), float(model.n_glass), float(model.n_water)]
    poses = paraxial_poses(rig_air, apparent, np.asarray(model.board_points), model.normal0, distance_mm, *indices)
    views = refractive.pad_views(uv_px, seen, poses)
    shared = jnp.asarray(refractive.pack(options, rig_air.left, rig_air.right, distance_mm))
    poses = np.asarray(refractive.fit_board_poses(dataclasses.replace(options, loss="linear"), model, shared, views.anchor, views)[0])
    return views._replace(anchor=jnp.asarray(poses)), poses
