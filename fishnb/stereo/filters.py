"""Match filters [Qu] and [Di] as boolean masks, one config type for the pipeline and the growth tables.

[Qu] keeps fish whose predicted quality is at least ``min_quality``
(``high``) in both images.  [Di] drops fish seen head-on or tail-on: a box
aspect ``w / h`` below ``min_box_aspect`` (1.5) in either image, or a
mouth -> caudal-fin line less than ``min_direction_angle_deg`` (45 deg) from
the left camera's optical axis (Seibold et al., Section 4.2, "Match
filtering").  Optionally, beyond the paper, matches whose keypoints do not
meet in 3D (a large reprojection error: usually a wrong match) are dropped
too.

Missing values are not judged: a NaN aspect, angle or reprojection error and
a quality outside :data:`~fishnb.keypoints.QUALITY_CLASSES` (``unknown``,
empty) pass the test they would feed - the row has nothing to judge it by.
Every comparison is written so (``~(value < limit)``, ``np.fmin``), never
with Python's ``min``/``max``, whose answer on NaN depends on argument
order.  :func:`filter_masks` is the core; :func:`drop_reasons` turns masks
into the ``reason`` text of a measurement table, at the edge.
"""

from dataclasses import asdict, dataclass

import numpy as np

from fishnb.errors import FishnbInputError
from fishnb.keypoints import QUALITY_CLASSES

NO_LENGTH = "no length: the mouth or caudal-fin rays do not meet in the water"


@dataclass(frozen=True)
class MeasurementFilters:
    """Which measurements count (the paper's defaults, Sec. 3.2); ``None`` switches a filter off."""

    min_quality: str | None = "high"  # both views at least this class [Qu]
    min_box_aspect: float | None = 1.5  # box width/height in both views [Di]
    min_direction_angle_deg: float | None = 45.0  # mouth->tail line vs optical axis [Di]
    max_reprojection_px: float | None = None

    def __post_init__(self):
        if self.min_quality is not None and self.min_quality not in QUALITY_CLASSES:
            raise FishnbInputError(f"minimum quality must be one of {', '.join(QUALITY_CLASSES)}, not {self.min_quality!r}")

    def as_dict(self) -> dict:
        return asdict(self)

    @property
    def kept_qualities(self) -> tuple[str, ...]:
        """The quality classes that pass [Qu]."""
        return QUALITY_CLASSES[QUALITY_CLASSES.index(self.min_quality):] if self.min_quality is not None else QUALITY_CLASSES


def box_aspect(boxes_px: np.ndarray) -> np.ndarray:
    """Width over height of ``(n, 4)`` boxes; NaN where the height is not positive."""
    height = boxes_px[:, 3] - boxes_px[:, 1]
    return (boxes_px[:, 2] - boxes_px[:, 0]) / np.where(height > 0, height, np.nan)


def quality_rank(names) -> np.ndarray:
    """Index of each quality name in :data:`QUALITY_CLASSES` (float), NaN for any other name."""
    rank = {q: float(i) for i, q in enumerate(QUALITY_CLASSES)}
    return np.array([rank.get(str(name).strip(), np.nan) for name in np.asarray(names, dtype=object)], float).reshape(-1)


def _not_below(limit: float):
    return lambda values: ~(np.asarray(values, float) < limit)  # NaN passes


def _passes(values, test, n: int) -> np.ndarray:
    return np.ones(n, bool) if values is None else np.asarray(test(values), bool).reshape(n)


def filter_masks(filters: MeasurementFilters, n: int, quality_left=None, quality_right=None, aspect_left=None, aspect_right=None,
                 angle_deg=None, reprojection_px=None) -> dict[str, np.ndarray]:
    """``{filter: (n,) bool, True = passes}`` for each filter switched on in ``filters``, in the order they apply.

    Keys ``quality``, ``box_aspect``, ``direction``, ``reprojection``.  An
    input given as ``None`` (a column a table lacks) lets every row pass
    that test; so do missing values (NaN, unknown quality).
    """
    masks = {}
    if filters.min_quality is not None:
        rank = _not_below(QUALITY_CLASSES.index(filters.min_quality))
        at_least = lambda names: rank(quality_rank(names))
        masks["quality"] = _passes(quality_left, at_least, n) & _passes(quality_right, at_least, n)
    if filters.min_box_aspect is not None:
        elongated = _not_below(filters.min_box_aspect)
        masks["box_aspect"] = _passes(aspect_left, elongated, n) & _passes(aspect_right, elongated, n)
    if filters.min_direction_angle_deg is not None:
        masks["direction"] = _passes(angle_deg, _not_below(filters.min_direction_angle_deg), n)
    if filters.max_reprojection_px is not None:
        masks["reprojection"] = _passes(reprojection_px, lambda px: ~(np.asarray(px, float) > filters.max_reprojection_px), n)
    return masks


def passes_all(masks: dict[str, np.ndarray], n: int) -> np.ndarray:
    """Rows that pass every mask."""
    return np.logical_and.reduce([np.ones(n, bool), *masks.values()])


def first_failures(masks: dict[str, np.ndarray], n: int) -> dict[str, int]:
    """How many rows each filter removes, a row counting for the first filter it fails."""
    remaining, failed = np.ones(n, bool), {}
    for name, mask in masks.items():
        failed[name] = int((remaining & ~mask).sum())
        remaining &= mask
    return failed


# ---------------------------------------------------------------- reasons (text, for measurement tables)


def _text(values) -> np.ndarray:
    return np.asarray(values, dtype=object)


def _formatted(template: str, values) -> np.ndarray:
    """``template % v`` for every value (``"%.2f"``: the digits of ``f"{v:.2f}"``), as Python strings."""
    return _text(np.char.mod(template, np.asarray(values, float)))


def _where(condition, text, n: int) -> np.ndarray:
    """``text`` where ``condition`` holds, ``""`` elsewhere: ``(n,)`` Python strings."""
    return np.where(np.broadcast_to(condition, (n,)), _text(text), "").astype(object)


def _joined(parts: list[np.ndarray]) -> np.ndarray:
    """Element-wise ``"; ".join`` of the non-empty strings of each column."""
    out = parts[0]
    for part in parts[1:]:
        out = np.where((out != "") & (part != ""), out + "; " + part, out + part)
    return out


def drop_reasons(quality_left, quality_right, aspect_left, aspect_right, angle_deg, measurable, filters: MeasurementFilters,
                 reprojection_px=None) -> list[str]:
    """Why each match is dropped under ``filters`` (``""`` for kept fish): :func:`filter_masks` written out; no loop over fish."""
    n = len(measurable)
    masks = filter_masks(filters, n, quality_left, quality_right, aspect_left, aspect_right, angle_deg, reprojection_px)
    parts = [_where(~np.asarray(measurable, bool), NO_LENGTH, n)]
    if "quality" in masks:
        left, right = _text(quality_left), _text(quality_right)
        parts.append(_where(~masks["quality"], "Qu: quality " + left + "/" + right + f" (left/right), keeping {'/'.join(filters.kept_qualities)}", n))
    if "box_aspect" in masks:
        aspect = np.fmin(np.asarray(aspect_left, float), np.asarray(aspect_right, float))  # the smaller known aspect
        parts.append(_where(~masks["box_aspect"], "Di: box aspect " + _formatted("%.2f", aspect) + f" < {filters.min_box_aspect:g}", n))
    if "direction" in masks:
        limit = filters.min_direction_angle_deg
        parts.append(_where(~masks["direction"], "Di: body " + _formatted("%.0f", angle_deg) + f" deg from the optical axis < {limit:g}", n))
    if "reprojection" in masks:
        limit = filters.max_reprojection_px
        parts.append(_where(~masks["reprojection"], "reprojection " + _formatted("%.1f", reprojection_px) + f" px > {limit:g} px: the keypoints do not meet in 3D", n))
    return _joined(parts).tolist()
