"""Every threshold of the measurement pipeline, with the paper's values as defaults."""

from dataclasses import dataclass, replace

from fishnb.errors import FishnbInputError
from fishnb.geometry.epipolar import DEPTH_RANGE_MM
from fishnb.stereo.filters import MeasurementFilters

COMPONENTS = ("Qu", "Te", "Di")
# The [Qu]/[Di] thresholds are MeasurementFilters' (the paper's); the config only names them for its flags.
_PAPER_FILTERS = MeasurementFilters()


@dataclass(frozen=True)
class PipelineConfig:
    """Switches and thresholds of matching, refinement, filters and triangulation.

    ``keypoint_stage`` [Kp, beyond the paper]: the keypoint stage finds each
    detection's keypoints again in a full-resolution crop (:mod:`fishnb.detect.topdown`);
    it runs with the detector, so it is switched apart from the filters.
    Components (the paper's abbreviations): ``Qu`` keep only fish whose
    predicted quality is at least ``min_quality`` (``high``) in both images; ``Te`` refine the right
    keypoints by template matching along the epipolar curve; ``Di`` drop
    fish with a box aspect ``w / h < min_aspect`` or whose mouth -> caudal-fin
    line is less than ``min_axis_angle_deg`` from the optical axis.
    :attr:`filters` is the one filter type (:mod:`fishnb.stereo.filters`)
    these switches and thresholds make.  A keypoint model may carry the
    reprojection limit its keypoints' matches pass (fitted on calibration
    sets, :mod:`fishnb.train.operating`): :meth:`with_keypoint_model` takes
    it (:func:`fishnb.stereo.measure_pairs` and
    :func:`fishnb.evaluate.detect_dataset` do, from their detector), and it
    applies where [Kp] runs, ``max_reprojection_px`` is unset and
    ``keypoint_limit`` is on.

    ``matching`` (see :mod:`fishnb.stereo.matching`): ``"paper"`` is the
    paper's cost ``L = (Lp + Ls + Lk) / 3`` with ``Lp`` the box centre's
    epipolar distance over ``epipolar_cap_px``, assigned greedily;
    ``"keypoints"`` (the default, beyond the paper) keeps the box-centre cap
    as a coarse gate, takes ``Lp`` from the RMS epipolar distance of the
    keypoints found in both images over ``keypoint_epipolar_cap_px``
    (infinite beyond: 20 px is about six times the spread of keypoints a few
    px off; the box centre stands in where no keypoint is shared) and
    assigns globally - the most pairs within the caps, then the cheapest.
    """

    keypoint_stage: bool = True
    quality_filter: bool = True
    template_refinement: bool = False
    direction_filter: bool = True
    # Matching (Section 4.2): L = (Lp + Ls + Lk) / 3, Lp = d / cap, infinite beyond the cap.
    matching: str = "keypoints"
    epipolar_cap_px: float = 150.0
    keypoint_epipolar_cap_px: float = 20.0
    max_cost: float = float("inf")
    depth_range_mm: tuple[float, float] = DEPTH_RANGE_MM
    # Keypoint refinement: 21 x 21 template, +-30 px search, <= 5 px from the epipolar curve.
    template_px: int = 21
    search_px: int = 30
    band_px: float = 5.0
    subpixel: bool = True
    # Keep the detector's keypoint unless the best correlation reaches this (the paper: no threshold).
    min_template_score: float = 0.0
    # Refinement along the epipolar curve (beyond the paper; curve_search=False is the paper's band search).
    curve_search: bool = True  # search on the left keypoint's epipolar curve (1/4-px steps, sub-pixel peak), then across it within band_px
    template_sigma_px: float = 3.0  # Gaussian weight of the template pixels around the keypoint (0: uniform, the paper)
    template_warp: bool = True  # stretch and turn the template as the fish's mouth -> caudal-fin axis is in the two views
    across_min_gain: float = 0.05  # leave the curve (<= band_px) only where that raises the correlation by this much
    min_curve_score: float = 0.8  # the curve search keeps the detector's keypoint below this correlation
    # Filters.
    min_quality: str = _PAPER_FILTERS.min_quality
    min_aspect: float = _PAPER_FILTERS.min_box_aspect
    min_axis_angle_deg: float = _PAPER_FILTERS.min_direction_angle_deg
    # Beyond the paper: drop matches whose five keypoints do not meet in 3D
    # (RMS reprojection error above this, px; VIAME uses 20).  None: the
    # keypoint model's limit where [Kp] runs and keypoint_limit is on, else off.
    max_reprojection_px: float | None = _PAPER_FILTERS.max_reprojection_px
    keypoint_limit: bool = True
    # The limit the keypoint model carries, set by with_keypoint_model (measure_pairs and detect_dataset call it).
    keypoint_max_reprojection_px: float | None = None
    # Triangulation: polish each 3D keypoint on its reprojection error.
    refine_points: bool = False

    @property
    def filters(self) -> MeasurementFilters:
        """The filters these switches and thresholds make: [Qu] and [Di] as switched, the reprojection test as set."""
        return MeasurementFilters(
            min_quality=self.min_quality if self.quality_filter else None,
            min_box_aspect=self.min_aspect if self.direction_filter else None,
            min_direction_angle_deg=self.min_axis_angle_deg if self.direction_filter else None,
            max_reprojection_px=self.reprojection_limit_px,
        )

    @property
    def reprojection_limit_px(self) -> float | None:
        """The reprojection limit that applies: ``max_reprojection_px`` if set, else the keypoint model's where [Kp] runs."""
        if self.max_reprojection_px is not None:
            return self.max_reprojection_px
        return self.keypoint_max_reprojection_px if self.keypoint_stage and self.keypoint_limit else None

    def with_keypoint_model(self, model) -> "PipelineConfig":
        """A copy with the reprojection limit that ``model`` (a :class:`fishnb.detect.topdown.KeypointModel`, or None) ships."""
        return replace(self, keypoint_max_reprojection_px=getattr(model, "max_reprojection_px", None))

    @property
    def components(self) -> str:
        """``"Kp,Qu,Te,Di"``-style name of the switched-on components (``"none"`` when none)."""
        flags = (self.keypoint_stage, self.quality_filter, self.template_refinement, self.direction_filter)
        on = [name for name, flag in zip(("Kp", *COMPONENTS), flags) if flag]
        return ",".join(on) or "none"

    def with_components(self, components: str) -> "PipelineConfig":
        """A copy with exactly the filters in ``"Qu,Te,Di"`` (any subset, ``""`` or ``"none"`` for none); [Kp] stays as it is."""
        names = [c.strip() for c in components.replace("+", ",").split(",") if c.strip() and c.strip().lower() != "none"]
        unknown = [c for c in names if c not in COMPONENTS]
        if unknown:
            raise FishnbInputError(f"unknown component(s) {', '.join(unknown)}: use any of Qu, Te, Di (e.g. --filters Qu,Di)")
        return replace(self, quality_filter="Qu" in names, template_refinement="Te" in names, direction_filter="Di" in names)
