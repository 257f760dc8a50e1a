"""Stereo matching of detections: the paper's cost and greedy assignment, or keypoint epipolar costs and a global assignment.

For fish ``i`` in the left image and ``j`` in the right (Seibold et al.,
Section 4.2), with box centres ``m``, widths ``w``, heights ``h`` and the five
keypoints ``p_k`` centred on their mean:

* ``Lp = d / cap`` with ``d`` the distance of ``m_j`` from the refractive
  epipolar curve of ``m_i``, infinite when ``d >= cap`` (150 px);
* ``Ls = (|w_i - w_j| / mean(w) + |h_i - h_j| / mean(h)) / 2``;
* ``Lk = sum_k |(p_ki - mean_i) - (p_kj - mean_j)| / (0.5 (w_i + w_j + h_i + h_j))``;

``L = (Lp + Ls + Lk) / 3``.  Greedy assignment then takes the cheapest
remaining pair until no finite cost is left (``matching="paper"``).

Box centres are not projections of one 3D point, and a 150 px cap lets a
fish seen in one image only pair with a stranger in the other.  The default
``matching="keypoints"`` keeps the box-centre cap as a coarse gate and, within
it, measures ``d`` on the keypoints instead: the RMS over the keypoints found
in both images of the distance ``e_k`` of right keypoint ``k`` from the
epipolar curve of left keypoint ``k``, ``d = sqrt(mean_k e_k^2)``, with
``Lp = d / keypoint_epipolar_cap_px`` (20 px), infinite beyond; the box
centre stands in for a pair with no keypoint in common.  The assignment is
global (:func:`global_assignment`): the most pairs within the caps, and the
cheapest among those.  Missing (NaN) keypoints drop out of ``d`` and ``Lk``,
and ``L`` is the mean of the terms that are defined.
"""

from typing import NamedTuple

import equinox as eqx
import numpy as np
from scipy.optimize import linear_sum_assignment

from fishnb.geometry.epipolar import DEPTH_RANGE_MM, EpipolarCurve, distance_to_curve, epipolar_curve
from fishnb.padding import pad_rows, padded_size
from fishnb.stereo.config import PipelineConfig


class MatchCosts(NamedTuple):
    """``(L, R)`` tables of the cost terms.

    ``epipolar_px`` is the box centres' distance before the cap,
    ``keypoint_epipolar_px`` the RMS keypoint distance ``d`` (NaN without a
    keypoint in common, beyond the box-centre cap, and with ``matching="paper"``);
    ``position`` is ``Lp`` of the chosen matching.
    """

    epipolar_px: np.ndarray
    position: np.ndarray
    size: np.ndarray
    keypoints: np.ndarray
    total: np.ndarray
    keypoint_epipolar_px: np.ndarray


class Matches(NamedTuple):
    """Matched detections: indices into the left and right detections, and the cost and epipolar distances of each pair."""

    left: np.ndarray
    right: np.ndarray
    cost: np.ndarray
    epipolar_px: np.ndarray
    keypoint_epipolar_px: np.ndarray


MATCHING = ("paper", "keypoints")


@eqx.filter_jit
def _distances(source, source_port, target, target_port, uv_source, uv_target, rows, cols, depth_range_mm, n_samples):
    curve = epipolar_curve(source, source_port, target, target_port, uv_source, depth_range_mm, n_samples)
    picked = EpipolarCurve(curve.points_px[rows], curve.valid[rows], curve.depth_mm)
    return distance_to_curve(picked, uv_target[cols])[0]


def epipolar_distances(rig, uv_left: np.ndarray, uv_right: np.ndarray, rows: np.ndarray, cols: np.ndarray, depth_range_mm=DEPTH_RANGE_MM, n_samples: int = 64) -> np.ndarray:
    """``(C, *K)`` distances (px) of right pixels ``uv_right[cols]`` from the epipolar curves of left pixels ``uv_left[rows]``.

    ``uv_left`` is ``(L, *K, 2)``, ``uv_right`` ``(R, *K, 2)``: pixel ``k`` of
    a right detection is measured against the curve of pixel ``k`` of the
    left one (``K`` may be empty: one pixel per detection).  NaN where either
    pixel is NaN (missing).  For a 150 px (box centres) or 20 px (keypoints)
    cap, 64 curve samples (chords within about 0.5 px of the curve) are
    plenty.  Detections are padded to at least 64 rows and the ``C`` pairs to
    256, 1024, 4096, ... (a power of four: each size is one compilation, and
    the padding stays under four times the work), so that few compiled
    functions serve all image pairs.
    """
    uv_left, uv_right = np.asarray(uv_left, float), np.asarray(uv_right, float)
    if len(rows) == 0:
        return np.zeros((0, *uv_left.shape[1:-1]))
    left = pad_rows(np.nan_to_num(uv_left), padded_size(len(uv_left), 64))
    right = pad_rows(np.nan_to_num(uv_right), padded_size(len(uv_right), 64))
    size = padded_size(len(rows), 256, growth=4)
    picked_rows, picked_cols = pad_rows(rows, size).astype(int), pad_rows(cols, size).astype(int)
    distances = _distances(*rig.view("left"), *rig.view("right"), left, right, picked_rows, picked_cols, tuple(depth_range_mm), n_samples)
    found = np.isfinite(uv_left[rows]).all(-1) & np.isfinite(uv_right[cols]).all(-1)
    return np.where(found, np.asarray(distances)[: len(rows)], np.nan)


def epipolar_distance_table(rig, uv_left: np.ndarray, uv_right: np.ndarray, depth_range_mm=DEPTH_RANGE_MM, n_samples: int = 64) -> np.ndarray:
    """``(L, R, *K)``: :func:`epipolar_distances` for every pair of left and right detections.

    Only the ``L R`` real pairs are measured (padded as :func:`epipolar_distances`
    says): a grid padded to 64 x 64 detections costs four to ten times more
    on a typical pair of 15-30 fish a side.
    """
    rows, cols = np.indices((len(uv_left), len(uv_right))).reshape(2, -1)
    distances = epipolar_distances(rig, uv_left, uv_right, rows, cols, depth_range_mm, n_samples)
    return distances.reshape(len(uv_left), len(uv_right), *np.shape(uv_left)[1:-1])


def rms_over_found(distances_px: np.ndarray) -> np.ndarray:
    """``sqrt(mean_k e_k^2)`` over the last axis, ignoring NaN; NaN where all are NaN."""
    found = np.isfinite(distances_px)
    count = found.sum(axis=-1)
    squares = np.where(found, distances_px, 0.0) ** 2
    return np.where(count > 0, np.sqrt(squares.sum(axis=-1) / np.maximum(count, 1)), np.nan)


def position_cost(distance_px: np.ndarray, cap_px: float) -> np.ndarray:
    """``Lp = d / cap``, infinite for ``d >= cap`` (and for NaN)."""
    return np.where(distance_px < cap_px, distance_px / cap_px, np.inf)


def box_centres(boxes_px: np.ndarray) -> np.ndarray:
    return 0.5 * (boxes_px[:, :2] + boxes_px[:, 2:])


def centre_curves(rig, boxes_px: np.ndarray, depth_range_mm=DEPTH_RANGE_MM) -> EpipolarCurve:
    """The epipolar curves in the right image of the centres of left boxes ``(n, 4)``: where their fish's right boxes lie."""
    return rig.epipolar_curve(box_centres(boxes_px), depth_range_mm=depth_range_mm)


def size_cost(boxes_left: np.ndarray, boxes_right: np.ndarray) -> np.ndarray:
    """``Ls``: relative width and height differences of the boxes."""
    w_l, h_l = (boxes_left[:, 2] - boxes_left[:, 0])[:, None], (boxes_left[:, 3] - boxes_left[:, 1])[:, None]
    w_r, h_r = (boxes_right[:, 2] - boxes_right[:, 0])[None], (boxes_right[:, 3] - boxes_right[:, 1])[None]
    return 0.5 * (np.abs(w_l - w_r) / (0.5 * (w_l + w_r)) + np.abs(h_l - h_r) / (0.5 * (h_l + h_r)))


def keypoint_cost(boxes_left, keypoints_left, boxes_right, keypoints_right) -> np.ndarray:
    """``Lk``: distance of the centred keypoint patterns, relative to the mean box size.

    Over the set ``S`` of keypoints found (not NaN) in both detections, with
    ``delta_k = p_ki - p_kj``: ``Lk = (K / |S|) sum_{k in S} |delta_k - mean_S(delta)|
    / (0.5 (w_i + w_j + h_i + h_j))`` - the paper's ``Lk`` when all ``K``
    keypoints are found; NaN when fewer than two are shared.
    """
    shared = np.isfinite(keypoints_left).all(-1)[:, None] & np.isfinite(keypoints_right).all(-1)[None]
    count = shared.sum(axis=-1)
    delta = np.where(shared[..., None], np.nan_to_num(keypoints_left)[:, None] - np.nan_to_num(keypoints_right)[None], 0.0)
    mean = delta.sum(axis=2, keepdims=True) / np.maximum(count, 1)[..., None, None]
    distance = np.where(shared, np.linalg.norm(delta - mean, axis=-1), 0.0).sum(axis=-1) * shared.shape[-1] / np.maximum(count, 1)
    w_l, h_l = boxes_left[:, 2] - boxes_left[:, 0], boxes_left[:, 3] - boxes_left[:, 1]
    w_r, h_r = boxes_right[:, 2] - boxes_right[:, 0], boxes_right[:, 3] - boxes_right[:, 1]
    return np.where(count >= 2, distance / (0.5 * (w_l[:, None] + w_r[None] + h_l[:, None] + h_r[None])), np.nan)


def keypoint_epipolar_table(rig, left, right, candidates: np.ndarray, config: PipelineConfig = PipelineConfig()) -> np.ndarray:
    """``(L, R)``: ``d = sqrt(mean_k e_k^2)`` over the keypoints found in both detections, for the ``candidates`` pairs only (NaN elsewhere)."""
    rows, cols = np.nonzero(candidates)
    table = np.full(candidates.shape, np.nan)
    table[rows, cols] = rms_over_found(epipolar_distances(rig, left.keypoints_px, right.keypoints_px, rows, cols, config.depth_range_mm))
    return table


def matching_costs(rig, left, right, config: PipelineConfig = PipelineConfig()) -> MatchCosts:
    """All cost terms between the detections of a pair (``left``/``right``: :class:`fishnb.detect.Detections`).

    ``Lp`` follows ``config.matching`` (see the module docstring); keypoint
    distances are computed only for pairs within the box centres' cap, which
    stays a coarse gate.  ``L`` is the mean of the defined terms,
    ``(Lp + Ls + Lk) / 3`` when all are.
    """
    if config.matching not in MATCHING:
        raise ValueError(f"matching must be one of {', '.join(MATCHING)}, not {config.matching!r}")
    epipolar = epipolar_distance_table(rig, box_centres(left.boxes_px), box_centres(right.boxes_px), config.depth_range_mm)
    position = position_cost(epipolar, config.epipolar_cap_px)
    keypoint_epipolar = keypoint_epipolar_table(rig, left, right, np.isfinite(position) & (config.matching == "keypoints"), config)
    position = np.where(np.isnan(keypoint_epipolar), position, position_cost(keypoint_epipolar, config.keypoint_epipolar_cap_px))
    size = size_cost(left.boxes_px, right.boxes_px)
    keypoints = keypoint_cost(left.boxes_px, left.keypoints_px, right.boxes_px, right.keypoints_px)
    total = np.nanmean(np.stack([position, size, keypoints]), axis=0)  # Lp is never NaN: no empty mean
    return MatchCosts(epipolar, position, size, keypoints, total, keypoint_epipolar)


def greedy_assignment(cost: np.ndarray, max_cost: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
    """Pairs ``(i, j)`` taken cheapest first, each row and column at most once, finite costs ``<= max_cost`` only.

    In rounds of array operations rather than a loop over the pairs: the
    pairs are ranked by cost (ties in row-major order, a stable sort) up to
    the first cost that is not allowed.  A pair that ranks first in its row
    and in its column comes, in the cheapest-first order, before anything
    that could block it, so each round takes all such pairs at once and
    retires their rows and columns (greedy matching is the matching of
    locally dominant pairs when ranks are distinct).  Pairs come cheapest first.
    """
    order = np.argsort(cost, axis=None, kind="stable")
    allowed = np.isfinite(cost.flat[order]) & (cost.flat[order] <= max_cost)
    stop = order.size if allowed.all() else int(np.argmin(allowed))
    blocked = order.size  # the rank of a pair that cannot be taken
    rank = np.full(cost.shape, blocked)
    rank.flat[order[:stop]] = np.arange(stop)
    rows, taken = np.arange(cost.shape[0]), np.zeros(cost.shape, bool)
    while stop and (rank < blocked).any():
        cols = rank.argmin(axis=1)
        dominant = (rank[rows, cols] < blocked) & (rank[:, cols].argmin(axis=0) == rows)
        taken[rows[dominant], cols[dominant]] = True
        rank[rows[dominant]] = blocked
        rank[:, cols[dominant]] = blocked
    return np.unravel_index(order[taken.flat[order]], cost.shape)


def global_assignment(cost: np.ndarray, max_cost: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
    """The most pairs ``(i, j)`` with a finite cost ``<= max_cost``, and among those the cheapest in total.

    Forbidden pairs get a penalty larger than the sum of all allowed costs,
    so :func:`scipy.optimize.linear_sum_assignment` trades any number of
    allowed costs for one more allowed pair; the forbidden pairs it still
    has to assign are dropped.
    """
    allowed = np.isfinite(cost) & (cost <= max_cost)
    if not allowed.any():
        return np.zeros(0, int), np.zeros(0, int)
    penalty = 1.0 + np.abs(cost[allowed]).sum()
    rows, cols = linear_sum_assignment(np.where(allowed, cost, penalty))
    keep = allowed[rows, cols]
    return rows[keep], cols[keep]


def match(rig, left, right, config: PipelineConfig = PipelineConfig(), costs: MatchCosts | None = None) -> Matches:
    """Match the detections of a stereo pair (costs are computed unless given), greedily or globally as ``config.matching`` says."""
    costs = costs if costs is not None else matching_costs(rig, left, right, config)
    assignment = global_assignment if config.matching == "keypoints" else greedy_assignment
    i, j = assignment(costs.total, config.max_cost)
    return Matches(i, j, costs.total[i, j], costs.epipolar_px[i, j], costs.keypoint_epipolar_px[i, j])
