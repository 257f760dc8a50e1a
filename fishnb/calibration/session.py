"""A whole calibration from a folder of shots: corners, in air, through the glass, report.

``calibrate_folder`` is what ``fishnb calibrate`` runs (DESIGN.md layout:
``DIR/air/{left,right}``, ``DIR/water/{left,right}``, pairs by sorted name);
``calibrate_water`` is the refractive stage alone, for corners from
elsewhere and for tests.
"""

from dataclasses import asdict, dataclass, replace
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import optimistix as optx

from fishnb.calibration import covariance as calibration_covariance
from fishnb.calibration import initial, refractive, report
from fishnb.calibration.board import Board
from fishnb.calibration.corners import Detection, detect_files, list_images, read_grey, suggest_board
from fishnb.calibration.pinhole import InAirCalibration, PairRms, calibrate_in_air, check_pairs
from fishnb.errors import FishnbInputError
from fishnb.geometry.rotation import perturb_unit, rotvec_to_matrix
from fishnb.rig import PORT_DEFAULTS, StereoRig
from fishnb.timing import StageTimer

MIN_WATER_VIEWS = 3


@dataclass(frozen=True)
class Glass:
    """The port's measured constants, as the user gave them."""

    thickness_mm: float
    n_air: float
    n_glass: float
    n_water: float


@dataclass(frozen=True, eq=False)
class DistanceSearch:
    """The grid search of :mod:`fishnb.calibration.initial`: candidate glass distances and their total PnP cost (px²)."""

    candidates_mm: np.ndarray
    cost: np.ndarray

    def as_dict(self) -> dict:
        return {"candidates_mm": self.candidates_mm.tolist(), "cost": self.cost.tolist()}


@dataclass(frozen=True)
class Start:
    """Where the joint refinement started: the glass distance, the user's guess (None: searched) and the search."""

    distance_mm: float
    guess_mm: float | None
    search: DistanceSearch | None

    def as_dict(self) -> dict:
        return {"distance_mm": self.distance_mm, "guess_mm": self.guess_mm, "search": None if self.search is None else self.search.as_dict()}


@dataclass(frozen=True)
class WaterRms:
    """RMS pixel error over the views each camera saw after the refinement (None if it saw none), and both before it."""

    left: float | None
    right: float | None
    before_refinement: float | None


@dataclass(frozen=True)
class WaterView(PairRms):
    """A water view's RMS errors after the refinement and the depth of its board behind the glass (mm)."""

    depth_mm: float


@dataclass(frozen=True, eq=False)
class WaterCalibration:
    """The refractive rig and everything the report says about it (:meth:`as_dict`: ``rig.json``'s ``calibration``)."""

    rig: StereoRig
    status: str  # "converged", or optimistix' result of a refinement that stopped
    steps: int
    options: refractive.Options
    glass: Glass
    initial: Start
    rms_px: WaterRms
    sigma_px: float  # corner noise estimated from the residuals
    degrees_of_freedom: int
    views: tuple[WaterView, ...]
    uncertainty: report.Uncertainty
    warnings: tuple[str, ...]
    initial_rms_px: np.ndarray  # (v, 2) before the joint refinement
    final_rms_px: np.ndarray  # (v, 2) after
    corner_errors_px: tuple  # (before, after), each (v, 2, k, 2)

    @property
    def corner_rms_px(self) -> tuple[float | None, float | None]:
        """RMS pixel error of every corner seen, both cameras together, before and after the refinement."""
        return _rms(self.initial_rms_px), _rms(self.final_rms_px)

    @property
    def covariance(self) -> np.ndarray:
        """(27, 27) over :data:`fishnb.calibration.covariance.PARAMETER_NAMES`, both problems together."""
        return self.uncertainty.covariance

    def as_dict(self) -> dict:
        return {
            "status": self.status,
            "steps": self.steps,
            "loss": self.options.loss,
            "loss_scale_px": self.options.loss_scale_px,
            "free_intrinsics": self.options.free_intrinsics,
            "glass": asdict(self.glass),
            "initial": self.initial.as_dict(),
            "rms_px": asdict(self.rms_px),
            "sigma_px": self.sigma_px,
            "degrees_of_freedom": self.degrees_of_freedom,
            "views": [asdict(v) for v in self.views],
            "port": {"normal": np.asarray(self.rig.port.normal).tolist(), "distance_mm": float(self.rig.port.distance)},
            "baseline_mm": self.rig.baseline_mm,
            "uncertainty": self.uncertainty.as_dict(),
            "warnings": list(self.warnings),
        }


def _rig(options, model, shared) -> StereoRig:
    left, right, port = refractive.unpack(options, model, jnp.asarray(shared))
    return StereoRig(left, right, port, port)


def calibrate_water(
    rig_air: StereoRig,
    board: Board,
    uv_px: np.ndarray,
    seen: np.ndarray,
    thickness_mm: float,
    n_glass: float = PORT_DEFAULTS["n_glass"],
    n_water: float = PORT_DEFAULTS["n_water"],
    n_air: float = PORT_DEFAULTS["n_air"],
    distance_guess_mm: float | None = None,
    options: refractive.Options = refractive.Options(),
    names: list[tuple[str, str]] | None = None,
    timer: StageTimer | None = None,
    intrinsics_covariance: np.ndarray | None = None,
) -> WaterCalibration:
    """Glass normal and distance, stereo pose and board poses from corners ``(v, 2, k, 2)`` of submerged boards.

    ``seen (v, 2)`` marks which camera found each board.  Without
    ``distance_guess_mm`` the start comes from the grid search of
    :mod:`fishnb.calibration.initial`; with it, from the guess.
    ``intrinsics_covariance (18, 18)``: the in-air intrinsics' covariance
    (:func:`fishnb.calibration.covariance.intrinsics_covariance`), carried
    into the glass and pose; None counts corner noise under water only.
    """
    timer = timer or StageTimer()
    if options.loss not in refractive.LOSSES:
        raise FishnbInputError(f"loss must be one of {', '.join(refractive.LOSSES)}, not {options.loss!r}")
    if rig_air.left.size != rig_air.right.size:
        raise FishnbInputError("the two cameras have different image sizes; fishnb calibrates identical cameras")
    names = names or [(f"view {i} left", f"view {i} right") for i in range(len(uv_px))]
    keep = seen.any(axis=1)
    if keep.sum() < MIN_WATER_VIEWS:
        raise FishnbInputError(f"water: the board was found in {keep.sum()} views; at least {MIN_WATER_VIEWS} are needed")
    uv_px, seen, names = uv_px[keep], seen[keep], [n for n, k in zip(names, keep) if k]
    board_points = board.object_points()
    model = refractive.Model(
        rig_air.left, rig_air.right, jnp.array([0.0, 0.0, 1.0]), *(jnp.asarray(float(x)) for x in (thickness_mm, n_air, n_glass, n_water)),
        jnp.asarray(board_points),
    )
    with timer.stage("initial guess"):
        apparent = initial.apparent_corners(rig_air, board_points, uv_px, seen)
        if distance_guess_mm is None:
            candidates = initial.distance_candidates(rig_air, apparent, model.normal0, thickness_mm)
            distance0, costs = initial.search_distance(options, model, rig_air, uv_px, seen, apparent, candidates)
            search = DistanceSearch(np.asarray(candidates), np.asarray(costs))
        else:
            distance0, search = float(distance_guess_mm), None
        views, poses0 = initial.start_poses(options, model, rig_air, uv_px, seen, apparent, distance0)
        shared0 = jnp.asarray(refractive.pack(options, rig_air.left, rig_air.right, distance0))
        errors_before = np.asarray(refractive.all_corner_errors(options, model, shared0, jnp.asarray(poses0), views))
    with timer.stage("joint refinement"):
        solution = refractive.refine(options, model, shared0, jnp.asarray(poses0), views)
        converged = bool(solution.result == optx.RESULTS.successful)
    with timer.stage("covariance"):
        # Re-centre the normal's chart on the estimate, so that δ = 0 there.
        fitted = refractive.Shared.unflatten(options, solution.shared)
        normal = perturb_unit(model.normal0, fitted.normal)
        model = refractive.Model(model.left, model.right, normal, model.thickness, model.n_air, model.n_glass, model.n_water, model.board_points)
        shared = fitted._replace(normal=jnp.zeros(2)).flat()
        information, sigma2, dof = calibration_covariance.water_information(model, shared, solution.poses, views)
        joint = calibration_covariance.stacked_covariance(information, sigma2, intrinsics_covariance, options.free_intrinsics)
        errors_after = np.asarray(refractive.all_corner_errors(options, model, shared, solution.poses, views))
    rms_before, rms_after = report.view_rms(errors_before, views), report.view_rms(errors_after, views)
    rig = _rig(options, model, shared)
    real = np.asarray(views.real)
    poses = np.asarray(solution.poses)[real]
    board_centres = np.einsum("vij,j->vi", np.asarray(rotvec_to_matrix(jnp.asarray(poses[:, :3]))), board.centre()) + poses[:, 3:]
    depths = board_centres @ np.asarray(normal) - float(rig.port.distance + rig.port.thickness)
    uncertainty = report.summarise_covariance(joint, intrinsics_covariance is not None or options.free_intrinsics)
    warnings = report.warnings_for(depths, rms_after, uncertainty.total.distance_std_mm, names)
    if not converged:
        warnings.insert(0, f"the joint refinement did not converge ({solution.result}); the rig is the last iterate")
    return WaterCalibration(
        rig, "converged" if converged else str(solution.result), int(solution.steps), options,
        Glass(thickness_mm, n_air, n_glass, n_water), Start(distance0, distance_guess_mm, search),
        WaterRms(_rms(rms_after[:, 0]), _rms(rms_after[:, 1]), _rms(rms_before)), float(np.sqrt(sigma2)), dof,
        tuple(WaterView(a, b, _value(r[0]), _value(r[1]), float(z)) for (a, b), r, z in zip(names, rms_after, depths)),
        uncertainty, tuple(warnings), rms_before, rms_after, (errors_before[real], errors_after[real]),
    )


def _rms(per_view_px: np.ndarray) -> float | None:
    """RMS over the views a camera saw (None when it saw none)."""
    seen = per_view_px[np.isfinite(per_view_px)]
    return float(np.sqrt(np.mean(seen**2))) if seen.size else None


def _value(x) -> float | None:
    return None if not np.isfinite(x) else float(x)


@dataclass(frozen=True, eq=False)
class FolderCalibration:
    """Result of :func:`calibrate_folder`: the rig (report :meth:`as_dict` under ``extra["calibration"]``) and the stages.

    ``water.warnings`` holds every warning of the session (in air, coverage, boards not found, through the glass).
    """

    rig: StereoRig
    board: Board
    air: InAirCalibration
    water: WaterCalibration
    detections: dict  # "air"/"water" -> (left list, right list) of Detection

    def as_dict(self) -> dict:
        board = {"cols": self.board.cols, "rows": self.board.rows, "square_mm": self.board.square_mm}
        return {**self.water.as_dict(), "board": board, "air": self.air.as_dict()}


def _no_board_error(detections: list[Detection], board: Board, medium: str) -> FishnbInputError:
    suggestion = suggest_board(read_grey(detections[0].path), board)
    hint = (
        f"; a {suggestion.cols}x{suggestion.rows} board is found in {detections[0].path}: did you mean --board {suggestion.cols}x{suggestion.rows}?"
        if suggestion
        else "; check --board COLSxROWS (inner corners: a board of 10x7 squares is 9x6)"
    )
    return FishnbInputError(f"{medium}: the {board.cols}x{board.rows} board was found in none of the {len(detections)} images" + hint)


def detect_folder(directory: Path, board: Board, progress: bool = True, timer: StageTimer | None = None) -> dict:
    """Corners of every image in the four folders, checked for pairing and sizes."""
    timer = timer or StageTimer()
    directory = Path(directory)
    files = {(m, s): list_images(directory / m / s) for m in ("air", "water") for s in ("left", "right")}
    ordered = [path for key in files for path in files[key]]
    with timer.stage("corners"):
        found = detect_files(ordered, board, progress=progress)
    detections, start = {}, 0
    for medium in ("air", "water"):
        sides = []
        for side in ("left", "right"):
            n = len(files[(medium, side)])
            sides.append(found[start : start + n])
            start += n
        check_pairs(*sides, medium)
        if not any(d.found for d in sides[0] + sides[1]):
            raise _no_board_error(sides[0], board, medium)
        detections[medium] = tuple(sides)
    return detections


def stack_corners(left: list[Detection], right: list[Detection], board: Board):
    """Corners ``(v, 2, k, 2)``, found flags ``(v, 2)`` and file names of paired detections."""
    uv = np.zeros((len(left), 2, board.n_corners, 2))
    seen = np.zeros((len(left), 2), bool)
    for i, pair in enumerate(zip(left, right)):
        for c, d in enumerate(pair):
            if d.found:
                uv[i, c], seen[i, c] = d.uv_px, True
    return uv, seen, [(str(a.path), str(b.path)) for a, b in zip(left, right)]


COVERAGE_MARGIN = 0.05  # of the centre-to-corner distance


def _coverage_warnings(detections: dict, rig_air: StereoRig) -> list[str]:
    """Warn where water corners reach farther from the image centre than any in-air corner:
    there the in-air distortion is extrapolated, and every pixel error feeds the glass distance."""
    warnings = []
    for c, side in enumerate(("left", "right")):
        camera = (rig_air.left, rig_air.right)[c]
        centre = np.asarray(camera.K)[:2, 2]
        corner = np.linalg.norm(np.asarray(camera.size) / 2)
        reach = {m: [np.linalg.norm(d.uv_px - centre, axis=1) / corner for d in detections[m][c] if d.found] for m in ("air", "water")}
        air, water = (np.concatenate(r) if r else np.zeros(1) for r in (reach["air"], reach["water"]))
        if np.quantile(water, 0.99) > air.max() + COVERAGE_MARGIN:
            warnings.append(
                f"{side} camera: the in-air boards reach {100 * air.max():.0f} % of the way to the image corners, the water boards "
                f"{100 * water.max():.0f} %; the distortion there is extrapolated: add in-air views near the image corners"
            )
    return warnings


def calibrate_folder(
    directory,
    board: Board,
    thickness_mm: float,
    n_glass: float = PORT_DEFAULTS["n_glass"],
    n_water: float = PORT_DEFAULTS["n_water"],
    n_air: float = PORT_DEFAULTS["n_air"],
    distance_guess_mm: float | None = None,
    options: refractive.Options = refractive.Options(),
    progress: bool = True,
    timer: StageTimer | None = None,
) -> FolderCalibration:
    """Calibrate a rig and its glass port from a calibration folder (see the module docstring)."""
    timer = timer or StageTimer()
    detections = detect_folder(directory, board, progress, timer)
    with timer.stage("in-air calibration"):
        air = calibrate_in_air(*detections["air"], board)
        intrinsics, sigma_air = calibration_covariance.intrinsics_covariance(air, board.object_points())
    left, right = detections["water"]
    uv, seen, names = stack_corners(left, right, board)
    water = calibrate_water(air.rig, board, uv, seen, thickness_mm, n_glass, n_water, n_air, distance_guess_mm, options, names, timer, intrinsics)
    not_found = tuple(f"water: board not found in {d.path}" for d in left + right if not d.found)
    water = replace(water, warnings=air.warnings + tuple(_coverage_warnings(detections, air.rig)) + not_found + water.warnings)
    air = replace(air, sigma_px=sigma_air)
    result = FolderCalibration(water.rig, board, air, water, detections)
    return replace(result, rig=water.rig.with_extra(calibration=result.as_dict()))


def _px(value) -> str:
    return "-" if value is None else f"{value:.3f} px"


def _sources_line(report: dict) -> str:
    """Where the glass's uncertainty comes from, in one line."""
    uncertainty = report["uncertainty"]
    if report["free_intrinsics"]:
        return "  (intrinsics re-fitted under water: the covariance is that of the water problem alone)"
    if not uncertainty.get("intrinsics_counted", False):
        return "  (corner noise under water only: the in-air intrinsics' errors are not counted)"
    water, air = (uncertainty["sources"][k] for k in ("water_corners", "in_air_intrinsics"))
    return (f"  of which corner noise under water ± {water['distance_std_mm']:.3f} mm, ± {water['normal_std_deg']:.4f} deg; "
            f"in-air intrinsics ± {air['distance_std_mm']:.3f} mm, ± {air['normal_std_deg']:.4f} deg")


def summary(report: dict) -> str:
    """A readable account of a calibration report (what ``fishnb calibrate`` prints)."""
    u = report["uncertainty"]
    rms = report["rms_px"]
    air = report.get("air", {}).get("rms_px", {})
    n_views = len(report["views"])
    lines = [
        f"refinement: {report['status']} after {report['steps']} steps ({report['loss']} loss, intrinsics {'free' if report['free_intrinsics'] else 'fixed'})",
    ]
    if air:
        lines.append(f"in air: RMS left {air['left']:.3f} px, right {air['right']:.3f} px, stereo {air['stereo']:.3f} px")
    lines += [
        f"through the glass: {n_views} views, RMS left {_px(rms['left'])}, right {_px(rms['right'])} "
        f"(before refinement {_px(rms['before_refinement'])})",
        f"glass distance {report['port']['distance_mm']:.3f} ± {u['distance_std_mm']:.3f} mm, "
        f"normal ({', '.join(f'{c:.5f}' for c in report['port']['normal'])}) ± {u['normal_std_deg']:.4f} deg",
        _sources_line(report),
        f"baseline {report['baseline_mm']:.2f} mm, right camera rotation ± {u['right_rotation_std_deg']:.4f} deg",
    ]
    start = report["initial"]
    lines.append(f"start: glass distance {start['distance_mm']:.1f} mm ({'your guess' if start['guess_mm'] is not None else 'grid search'})")
    lines += [f"warning: {w}" for w in report["warnings"]]
    return "\n".join(lines)
