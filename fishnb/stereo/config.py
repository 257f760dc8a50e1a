"""Every threshold of the measurement pipeline, with the paper's values as defaults."""

from dataclasses import dataclass, replace

from fishnb.errors import FishnbInputError

COMPONENTS = ("Qu", "Te", "Di")


@dataclass(frozen=True)
class PipelineConfig:
    """Switches and thresholds of matching, refinement, filters and triangulation.

    Components (the paper's abbreviations): ``Qu`` keep only fish whose
    predicted quality is ``high`` in both images; ``Te`` refine the right
    keypoints by template matching along the epipolar curve; ``Di`` drop
    fish with a box aspect ``w / h < min_aspect`` or whose mouth -> caudal-fin
    line is less than ``min_axis_angle_deg`` from the optical axis.
    """

    quality_filter: bool = True
    template_refinement: bool = False
    direction_filter: bool = True
    # Matching (Section 4.2): L = (Lp + Ls + Lk) / 3, Lp = d / cap, infinite beyond the cap.
    epipolar_cap_px: float = 150.0
    max_cost: float = float("inf")
    depth_range_mm: tuple[float, float] = (10.0, 1500.0)
    # Keypoint refinement: 21 x 21 template, +-30 px search, <= 5 px from the epipolar curve.
    template_px: int = 21
    search_px: int = 30
    band_px: float = 5.0
    subpixel: bool = True
    # Keep the detector's keypoint unless the best correlation reaches this (the paper: no threshold).
    min_template_score: float = 0.0
    # Filters.
    keep_quality: tuple[str, ...] = ("high",)
    min_aspect: float = 1.5
    min_axis_angle_deg: float = 45.0
    # Beyond the paper: drop matches whose five keypoints do not meet in 3D
    # (RMS reprojection error above this, px; VIAME uses 20).  None = off.
    max_reprojection_px: float | None = None
    # Triangulation: polish each 3D keypoint on its reprojection error.
    refine_points: bool = False

    @property
    def components(self) -> str:
        """``"Qu,Te,Di"``-style name of the switched-on components (``"none"`` when none)."""
        on = [name for name, flag in zip(COMPONENTS, (self.quality_filter, self.template_refinement, self.direction_filter)) if flag]
        return ",".join(on) or "none"

    def with_components(self, components: str) -> "PipelineConfig":
        """A copy with exactly the components in ``"Qu,Te,Di"`` (any subset, ``""`` or ``"none"`` for none)."""
        names = [c.strip() for c in components.replace("+", ",").split(",") if c.strip() and c.strip().lower() != "none"]
        unknown = [c for c in names if c not in COMPONENTS]
        if unknown:
            raise FishnbInputError(f"unknown component(s) {', '.join(unknown)}: use any of Qu, Te, Di (e.g. --filters Qu,Di)")
        return replace(self, quality_filter="Qu" in names, template_refinement="Te" in names, direction_filter="Di" in names)
