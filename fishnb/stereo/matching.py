"""Stereo matching of detections: the paper's three cost terms and greedy assignment.

For fish ``i`` in the left image and ``j`` in the right (Seibold et al.,
Section 4.2), with box centres ``m``, widths ``w``, heights ``h`` and the five
keypoints ``p_k`` centred on their mean:

* ``Lp = d / cap`` with ``d`` the distance of ``m_j`` from the refractive
  epipolar curve of ``m_i``, infinite when ``d >= cap`` (150 px);
* ``Ls = (|w_i - w_j| / mean(w) + |h_i - h_j| / mean(h)) / 2``;
* ``Lk = sum_k |(p_ki - mean_i) - (p_kj - mean_j)| / (0.5 (w_i + w_j + h_i + h_j))``;

``L = (Lp + Ls + Lk) / 3``.  Greedy assignment then takes the cheapest
remaining pair until no finite cost is left.
"""

from typing import NamedTuple

import equinox as eqx
import numpy as np

from fishnb.geometry.epipolar import EpipolarCurve, distance_to_curve, epipolar_curve
from fishnb.stereo.config import PipelineConfig


class MatchCosts(NamedTuple):
    """``(L, R)`` tables of the cost terms; ``epipolar_px`` is the raw distance before the cap."""

    epipolar_px: np.ndarray
    position: np.ndarray
    size: np.ndarray
    keypoints: np.ndarray
    total: np.ndarray


class Matches(NamedTuple):
    """Matched detections: indices into the left and right detections, and the cost of each pair."""

    left: np.ndarray
    right: np.ndarray
    cost: np.ndarray
    epipolar_px: np.ndarray


def padded_size(n: int, minimum: int = 16) -> int:
    """The next power of two >= ``n`` (at least ``minimum``): few distinct shapes, few JAX compilations."""
    return max(minimum, 1 << max(int(n) - 1, 0).bit_length())


def pad_rows(values: np.ndarray, size: int, fill: float = 0.0) -> np.ndarray:
    out = np.full((size, *values.shape[1:]), fill, dtype=float)
    out[: len(values)] = values
    return out


@eqx.filter_jit
def _distance_table(source, source_port, target, target_port, uv_source, uv_target, depth_range_mm, n_samples):
    curve = epipolar_curve(source, source_port, target, target_port, uv_source, depth_range_mm, n_samples)
    table = EpipolarCurve(curve.points_px[:, None], curve.valid[:, None], curve.depth_mm)
    return distance_to_curve(table, uv_target)[0]


def epipolar_distance_table(rig, uv_left: np.ndarray, uv_right: np.ndarray, depth_range_mm=(10.0, 1500.0), n_samples: int = 64) -> np.ndarray:
    """``(L, R)`` distances (px) of right pixels from the epipolar curves of left pixels.

    For box centres against a 150 px cap, 64 curve samples (chords within
    about 0.5 px of the curve) are plenty; inputs are padded to at least 64
    rows so that most pairs share one compiled function.
    """
    n_left, n_right = len(uv_left), len(uv_right)
    if n_left == 0 or n_right == 0:
        return np.zeros((n_left, n_right))
    left = pad_rows(np.asarray(uv_left, float), padded_size(n_left, 64))
    right = pad_rows(np.asarray(uv_right, float), padded_size(n_right, 64))
    table = _distance_table(*rig.view("left"), *rig.view("right"), left, right, tuple(depth_range_mm), n_samples)
    return np.asarray(table)[:n_left, :n_right]


def box_centres(boxes_px: np.ndarray) -> np.ndarray:
    return 0.5 * (boxes_px[:, :2] + boxes_px[:, 2:])


def size_cost(boxes_left: np.ndarray, boxes_right: np.ndarray) -> np.ndarray:
    """``Ls``: relative width and height differences of the boxes."""
    w_l, h_l = (boxes_left[:, 2] - boxes_left[:, 0])[:, None], (boxes_left[:, 3] - boxes_left[:, 1])[:, None]
    w_r, h_r = (boxes_right[:, 2] - boxes_right[:, 0])[None], (boxes_right[:, 3] - boxes_right[:, 1])[None]
    return 0.5 * (np.abs(w_l - w_r) / (0.5 * (w_l + w_r)) + np.abs(h_l - h_r) / (0.5 * (h_l + h_r)))


def keypoint_cost(boxes_left, keypoints_left, boxes_right, keypoints_right) -> np.ndarray:
    """``Lk``: distance of the centred keypoint patterns, relative to the mean box size."""
    centred_l = keypoints_left - keypoints_left.mean(axis=1, keepdims=True)
    centred_r = keypoints_right - keypoints_right.mean(axis=1, keepdims=True)
    distance = np.linalg.norm(centred_l[:, None] - centred_r[None], axis=-1).sum(axis=-1)
    w_l, h_l = boxes_left[:, 2] - boxes_left[:, 0], boxes_left[:, 3] - boxes_left[:, 1]
    w_r, h_r = boxes_right[:, 2] - boxes_right[:, 0], boxes_right[:, 3] - boxes_right[:, 1]
    return distance / (0.5 * (w_l[:, None] + w_r[None] + h_l[:, None] + h_r[None]))


def matching_costs(rig, left, right, config: PipelineConfig = PipelineConfig()) -> MatchCosts:
    """All cost terms between the detections of a pair (``left``/``right``: :class:`fishnb.detect.Detections`)."""
    epipolar = epipolar_distance_table(rig, box_centres(left.boxes_px), box_centres(right.boxes_px), config.depth_range_mm)
    position = np.where(epipolar < config.epipolar_cap_px, epipolar / config.epipolar_cap_px, np.inf)
    size = size_cost(left.boxes_px, right.boxes_px)
    keypoints = keypoint_cost(left.boxes_px, left.keypoints_px, right.boxes_px, right.keypoints_px)
    return MatchCosts(epipolar, position, size, keypoints, (position + size + keypoints) / 3.0)


def greedy_assignment(cost: np.ndarray, max_cost: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
    """Pairs ``(i, j)`` taken cheapest first, each row and column at most once, finite costs ``<= max_cost`` only."""
    order = np.argsort(cost, axis=None, kind="stable")
    rows, cols = np.unravel_index(order, cost.shape)
    used_rows, used_cols = np.zeros(cost.shape[0], bool), np.zeros(cost.shape[1], bool)
    left, right = [], []
    for i, j in zip(rows, cols):
        if not np.isfinite(cost[i, j]) or cost[i, j] > max_cost:
            break
        if used_rows[i] or used_cols[j]:
            continue
        used_rows[i] = used_cols[j] = True
        left.append(i)
        right.append(j)
    return np.asarray(left, int), np.asarray(right, int)


def match(rig, left, right, config: PipelineConfig = PipelineConfig(), costs: MatchCosts | None = None) -> Matches:
    """Match the detections of a stereo pair (costs are computed unless given)."""
    costs = costs if costs is not None else matching_costs(rig, left, right, config)
    i, j = greedy_assignment(costs.total, config.max_cost)
    return Matches(i, j, costs.total[i, j], costs.epipolar_px[i, j])
