"""Simulated measurement tables with known growth (for tests, notebook 06 and benchmarks).

SIMULATED, not measured: these tables have the columns ``fishnb measure``
writes, but their lengths come from a growth model plus noise, not from
images.  They stand in for real sessions until sample measurements exist, and
they carry the truth (``true_fish``, ``true_length_mm``) so that every
estimate can be checked.

The truth is a tank population from :mod:`fishnb.synth.population`
(individual von Bertalanffy curves).  Each session films ``clips`` clips of
``frames`` consecutive frames; a share ``in_view`` of the tank swims in view
during a clip (a random walk: ``speed_mm_s``, turning ``turn_sd_deg`` per
frame, inside the tank's volume in the left-camera frame).  Each fish in each
frame is missed with probability ``miss_rate``, else measured with

* length noise ``length_sd_mm / max(sin a, 0.25)``, ``a`` the angle between
  the fish's axis and the optical axis (a fish heading at the camera is
  foreshortened and measured worse), reported as the row's ``length_sd_mm``
  as ``fishnb measure`` reports its standard error,
* quality classes per view drawn from a score that rises with ``a``, box
  aspect ``~ 4 sin a``, and
* outliers (a bad match or a bent fish: length x U(0.55, 0.85) or
  U(1.15, 1.45)) at ``outlier_rate``, 2.5x more often for medium and 6x for
  low quality - so the paper's filters (quality, aspect, direction) matter.

:func:`measurements_from_truth` applies the same measurement model to the
3D truth of a rendered dataset (``fishnb synth --sessions``: ``truth.csv``).
"""

from dataclasses import dataclass

import numpy as np
import pandas as pd

from fishnb.keypoints import QUALITY_CLASSES, axis_angle_deg
from fishnb.synth.population import GrowthModel, draw_population, population_table, session_dates, session_days

OUTLIER_FACTOR = {"high": 1.0, "medium": 2.5, "low": 6.0}
UP = np.array([0.0, -1.0, 0.0])  # image "up" in the left-camera frame (y points down)


@dataclass(frozen=True)
class MeasurementSimulation:
    """How simulated measurements are made (defaults: a good pipeline on a crowded tank)."""

    clips: int = 2
    frames: int = 6
    fps: float = 4.0
    in_view: float = 0.5
    miss_rate: float = 0.2
    length_sd_mm: float = 2.0
    outlier_rate: float = 0.04
    speed_mm_s: float = 60.0  # about a body length per second, as the synthetic aquarium's swimmers
    turn_sd_deg: float = 12.0  # per frame
    tank_min_mm: tuple = (-160.0, -110.0, 230.0)
    tank_max_mm: tuple = (160.0, 110.0, 520.0)


def simulate_sessions(
    model: GrowthModel = GrowthModel(),
    sessions: int = 6,
    days_between: float = 14.0,
    fish: int = 60,
    seed: int = 0,
    start_date: str = "2025-03-03",
    simulation: MeasurementSimulation = MeasurementSimulation(),
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """A SIMULATED measurement table of one tank over dated sessions, and its truth.

    Returns ``(measurements, population)``: the table as ``fishnb measure``
    writes it plus ``clip, true_fish, true_length_mm``, and the population
    table of :func:`fishnb.synth.population.population_table` (true length
    of every fish at every session).
    """
    rng = np.random.default_rng(seed)
    days = session_days(sessions, days_between)
    population = population_table(draw_population(rng, fish, model, days), days, session_dates(start_date, days))
    return simulate_measurements(population, rng, simulation), population


def median_fish_curve(model: GrowthModel, days, n: int = 100_000, seed: int = 0) -> tuple[float, float, float]:
    """``(L_inf_mm, k_per_day, t0_day)`` of the curve followed by the median length of a large population.

    A fit to session medians estimates this curve.  It equals the model's
    median parameters for a cohort (small ``t0`` spread), but a mixed-age tank
    with varying ``L_inf`` and the generator's 15-80 mm limits follows a
    flatter one (e.g. k 0.0137 instead of 0.015 over 8 sessions 14 days apart
    for the default :class:`~fishnb.synth.population.GrowthModel`).
    """
    from fishnb.growth.fit import fit_von_bertalanffy
    from fishnb.synth.population import von_bertalanffy

    days = np.asarray(days, float)
    population = draw_population(np.random.default_rng(seed), n, model, days)
    lengths = von_bertalanffy(days[None], *(population[c].to_numpy()[:, None] for c in ("L_inf_mm", "k_per_day", "t0_day")))
    fit, _ = fit_von_bertalanffy(days, np.median(lengths, axis=0), np.full(len(days), 0.01), absolute_sigma=True)
    return fit.L_inf_mm, fit.k_per_day, fit.t0_day


def simulate_measurements(population: pd.DataFrame, rng: np.random.Generator, simulation: MeasurementSimulation = MeasurementSimulation()) -> pd.DataFrame:
    """SIMULATED measurements of a population table (``fish, session, length_mm`` per fish and session)."""
    tables = []
    for index, (session, fish) in enumerate(population.groupby("session", sort=True)):
        for clip in range(simulation.clips):
            chosen = fish.iloc[np.flatnonzero(rng.random(len(fish)) < simulation.in_view)]
            tracks = _swim(rng, len(chosen), simulation)
            for frame, (centre_mm, heading) in enumerate(tracks):
                pair = f"s{index:02d}_c{clip:04d}_f{frame:02d}"
                columns = observe(rng, chosen["length_mm"].to_numpy(), centre_mm, heading, simulation)
                tables.append(_rows(pair, session, clip, frame, simulation.fps, chosen["fish"].to_numpy(), chosen["length_mm"].to_numpy(), columns))
    return pd.concat(tables, ignore_index=True)


def _swim(rng, n: int, simulation: MeasurementSimulation) -> list:
    """Body centres (n, 3) and headings (n, 3) of ``n`` fish over the clip's frames: a random walk inside the tank."""
    low, high = np.asarray(simulation.tank_min_mm), np.asarray(simulation.tank_max_mm)
    centre = rng.uniform(low, high, (n, 3))
    yaw, pitch = rng.uniform(0, 2 * np.pi, n), np.radians(rng.normal(0, 10, n))
    step_mm = simulation.speed_mm_s / simulation.fps
    frames = []
    for _ in range(simulation.frames):
        heading = np.stack([np.cos(pitch) * np.cos(yaw), np.sin(pitch), np.cos(pitch) * np.sin(yaw)], axis=1)
        frames.append((centre.copy(), heading))
        centre = centre + heading * step_mm * rng.uniform(0.5, 1.5, (n, 1))
        outside = (centre < low) | (centre > high)
        yaw = np.where(outside[:, [0, 2]].any(1), yaw + np.pi, yaw) + np.radians(rng.normal(0, simulation.turn_sd_deg, n))
        pitch = 0.8 * pitch + np.radians(rng.normal(0, 5, n))
        centre = np.clip(centre, low, high)
    return frames


def observe(rng, true_length_mm, centre_mm, heading, simulation: MeasurementSimulation, quality=None) -> dict:
    """Measured columns of fish with true lengths (n,), body centres (n, 3) and unit headings (n, 3, tail->mouth).

    ``quality`` (2, n) class names per view, drawn from the viewing angle when
    None.  Missed fish get ``status = dropped`` and no length.
    """
    n = len(true_length_mm)
    angle_deg = axis_angle_deg(heading, (0.0, 0.0, 1.0))  # the optical axis of the simulated camera
    sine = np.sin(np.radians(angle_deg))
    if quality is None:
        score = (angle_deg[None] - 30.0) / 15.0 + rng.normal(0, 1, (2, n))
        quality = np.where(score > 0, "high", np.where(score > -1.5, "medium", "low"))
        p_high = 1 / (1 + np.exp(-2 * score))
    else:
        p_high = np.where(quality == "high", 0.9, np.where(quality == "medium", 0.4, 0.1))
    rank = {q: i for i, q in enumerate(QUALITY_CLASSES)}
    worst = np.minimum(*(np.array([rank[q] for q in side], int).reshape(n) for side in quality))
    outlier = rng.random(n) < simulation.outlier_rate * np.array([OUTLIER_FACTOR[q] for q in QUALITY_CLASSES])[worst]
    factor = np.where(rng.random(n) < 0.5, rng.uniform(0.55, 0.85, n), rng.uniform(1.15, 1.45, n))
    sd = simulation.length_sd_mm / np.maximum(sine, 0.25)
    length = true_length_mm + rng.normal(0, 1, n) * sd
    length = np.where(outlier, true_length_mm * factor, length)
    missed = rng.random(n) < simulation.miss_rate
    centre = centre_mm + rng.normal(0, 1.0, (n, 3))
    columns = {
        "status": np.where(missed, "dropped", "measured"), "reason": np.where(missed, "not matched (simulated)", ""),
        "length_mm": np.where(missed, np.nan, length), "length_sd_mm": np.where(missed, np.nan, sd),
        "quality_left": quality[0], "quality_right": quality[1], "p_high_left": p_high[0], "p_high_right": p_high[1],
        "box_aspect_left": np.maximum(4 * sine, 1.0) * rng.uniform(0.92, 1.08, n),
        "box_aspect_right": np.maximum(4 * sine, 1.0) * rng.uniform(0.92, 1.08, n),
        "direction_angle_deg": angle_deg, "reprojection_px": np.abs(rng.normal(0, 0.8, n)) + np.where(outlier, rng.uniform(2, 8, n), 0.0),
    }
    body = length[:, None] * heading
    side = np.cross(heading, UP)
    up = np.cross(side, heading)
    up /= np.maximum(np.linalg.norm(up, axis=1, keepdims=True), 1e-9)
    keypoints = {
        "mouth": centre + body / 2, "eye": centre + 0.38 * body, "dorsal_fin": centre + 0.05 * body + 0.12 * length[:, None] * up,
        "ventral_fin": centre + 0.05 * body - 0.1 * length[:, None] * up, "caudal_fin": centre - body / 2,
    }
    for name, point in keypoints.items():
        for axis, values in zip("xyz", point.T):
            columns[f"{name}_{axis}"] = np.where(missed, np.nan, values)
    return columns


def _rows(pair, session, clip, frame, fps, true_fish, true_length_mm, columns) -> pd.DataFrame:
    n = len(true_fish)
    return pd.DataFrame({
        "pair": pair, "session": session, "clip": clip, "frame": frame, "time_s": frame / fps,
        "fish": [f"{pair}:{k}" for k in range(n)], **columns, "true_fish": true_fish, "true_length_mm": true_length_mm,
    })


def measurements_from_truth(truth: pd.DataFrame, rng: np.random.Generator, simulation: MeasurementSimulation = MeasurementSimulation()) -> pd.DataFrame:
    """SIMULATED measurements of the fish of a rendered dataset's ``truth.csv`` (3D keypoints, quality labels).

    Fish unlabelled in a view (outside it) are dropped; the labelled quality
    classes are used; lengths, outliers and misses follow :func:`observe`.
    """
    fish = truth.drop_duplicates(["pair", "fish"]).set_index(["pair", "fish"])
    points = truth.set_index(["pair", "fish", "keypoint"])[["x", "y", "z"]]
    mouth = points.xs("mouth", level="keypoint").loc[fish.index].to_numpy(float)
    tail = points.xs("caudal_fin", level="keypoint").loc[fish.index].to_numpy(float)
    heading = (mouth - tail) / np.linalg.norm(mouth - tail, axis=1, keepdims=True)
    quality = np.stack([fish[f"quality_{side}"].fillna("").astype(str).replace("", "low").to_numpy() for side in ("left", "right")])
    columns = observe(rng, fish["length_mm"].to_numpy(float), (mouth + tail) / 2, heading, simulation, quality)
    unseen = (fish["quality_left"].fillna("") == "").to_numpy() | (fish["quality_right"].fillna("") == "").to_numpy()
    columns["status"] = np.where(unseen, "dropped", columns["status"])
    columns["reason"] = np.where(unseen, "outside a view", columns["reason"])
    columns["length_mm"] = np.where(unseen, np.nan, columns["length_mm"])
    columns["length_sd_mm"] = np.where(unseen, np.nan, columns["length_sd_mm"])
    pairs = fish.index.get_level_values("pair")
    out = pd.DataFrame({
        "pair": pairs, "session": fish["session"].to_numpy(), "clip": fish["clip"].to_numpy(), "frame": fish["frame"].to_numpy(),
        "time_s": fish["time_s"].to_numpy(), "fish": [f"{p}:{k}" for p, k in zip(pairs, fish.groupby(level="pair").cumcount())],
        **columns, "true_fish": fish.index.get_level_values("fish"), "true_length_mm": fish["length_mm"].to_numpy(float),
    })
    return out.reset_index(drop=True)
