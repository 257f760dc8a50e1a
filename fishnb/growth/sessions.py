"""Length distributions per session: robust summaries with bootstrap confidence intervals, and a KDE.

A session's sample is its track lengths (one per fish seen in a clip, see
:mod:`fishnb.growth.tracks`).  Besides the median and quantiles it reports the
trimmed mean (the mean of the middle ``1 - 2 trim`` of the sorted lengths,
robust like the median but less grainy) and, from ``B`` resamples of the
tracks with replacement (percentile bootstrap, Efron & Tibshirani 1993), the
standard errors and ``ci`` intervals of the median, the trimmed mean and the
interquartile range (and the standard error of its logarithm, for ratios).  The median's standard error weights the session in the
growth fit; the resampled medians feed the fit's bootstrap.  Resampling
tracks carries both the fish's real size differences and their measurement
errors into that standard error, which is why the fit needs no other weight.

Where the tracks have measurement errors ``σ_i`` (``length_sd_mm``), the
spread splits into its two parts (:func:`variance_components`, the method
of moments of a random-effects model ``L_i = μ + b_i + e_i``, ``var b = τ²``,
``var e_i = σ_i²``): the track lengths' variance ``s²`` is ``τ² + mean σ²``, so
the real size variation between fish is ``τ² = max(s² - mean σ², 0)`` and the
share of measurement error ``mean σ² / s²``.  The efficient mean of such a
sample weights each fish by ``1 / (τ² + σ_i²)``: ``weighted_mean_mm`` with
standard error ``(Σ w_i)^(-1/2)`` (DerSimonian and Laird 1986) - almost the
plain mean when fish differ far more than they are mis-measured.
"""

import zlib
from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd

from fishnb.growth.tracks import MAD_TO_SD

QUANTILES = (0.05, 0.25, 0.75, 0.95)


@dataclass(frozen=True)
class SessionOptions:
    """Bootstrap size and seed, trimming, interval level, and the fewest tracks a session needs to enter a fit."""

    n_boot: int = 1000
    trim: float = 0.1
    ci: float = 0.95
    seed: int = 0
    min_tracks: int = 5

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class Sessions:
    """Per-session summary ``table`` (one row per group and session, by day) and resampled medians (rows, n_boot)."""

    table: pd.DataFrame
    boot_median_mm: np.ndarray

    def of_group(self, group: str) -> "Sessions":
        rows = (self.table["group"] == group).to_numpy()
        return Sessions(self.table[rows].reset_index(drop=True), self.boot_median_mm[rows])


def trimmed_mean(sorted_values: np.ndarray, trim: float) -> np.ndarray:
    """Mean of ``sorted_values`` (..., n) without the ``floor(trim n)`` smallest and largest."""
    n = sorted_values.shape[-1]
    cut = int(np.floor(trim * n))
    return sorted_values[..., cut : n - cut].mean(axis=-1)


def summarise_lengths(lengths_mm: np.ndarray, rng: np.random.Generator, options: SessionOptions) -> tuple[dict, np.ndarray]:
    """Summary of one sample of lengths (n,) and its ``n_boot`` resampled medians."""
    x = np.sort(np.asarray(lengths_mm, float))
    n = len(x)
    q05, q25, q75, q95 = np.quantile(x, QUANTILES)
    resampled = np.sort(x[rng.integers(0, n, (options.n_boot, n))], axis=1)
    medians = np.median(resampled, axis=1)
    trimmed = trimmed_mean(resampled, options.trim)
    iqr = np.subtract(*np.quantile(resampled, [0.75, 0.25], axis=1))
    tail = (1 - options.ci) / 2
    interval = lambda draws: np.quantile(draws, [tail, 1 - tail])
    summary = {
        "n_tracks": n,
        "median_mm": float(np.median(x)), "median_se_mm": float(medians.std(ddof=1)) if n > 1 else np.nan,
        "median_ci_low_mm": interval(medians)[0], "median_ci_high_mm": interval(medians)[1],
        "trimmed_mean_mm": float(trimmed_mean(x, options.trim)), "trimmed_mean_se_mm": float(trimmed.std(ddof=1)) if n > 1 else np.nan,
        "trimmed_mean_ci_low_mm": interval(trimmed)[0], "trimmed_mean_ci_high_mm": interval(trimmed)[1],
        "mean_mm": float(x.mean()), "sd_mm": float(x.std(ddof=1)) if n > 1 else np.nan,
        "q05_mm": q05, "q25_mm": q25, "q75_mm": q75, "q95_mm": q95,
        "iqr_mm": q75 - q25, "iqr_se_mm": float(iqr.std(ddof=1)) if n > 1 else np.nan,
        "log_iqr_se": float(np.log(iqr[iqr > 0]).std(ddof=1)) if (iqr > 0).sum() > 1 else np.nan,
        "mad_mm": float(np.median(np.abs(x - np.median(x))) * MAD_TO_SD),
    }
    return summary, medians


def variance_components(lengths_mm: np.ndarray, sd_mm: np.ndarray) -> dict:
    """Measurement error vs real size variation of one sample of track lengths, and its random-effects mean (module docstring).

    All NaN unless every track has a measurement error and there are two tracks or more.
    """
    x, sd = np.asarray(lengths_mm, float), np.asarray(sd_mm, float)
    keys = ("measurement_sd_mm", "between_fish_sd_mm", "measurement_share", "weighted_mean_mm", "weighted_mean_se_mm")
    if len(x) < 2 or not np.isfinite(sd).all():
        return dict.fromkeys(keys, np.nan)
    total, measurement = x.var(ddof=1), float(np.mean(sd**2))
    between = max(total - measurement, 0.0)
    weights = 1.0 / (between + sd**2)
    share = min(measurement / total, 1.0) if total > 0 else 1.0
    return dict(zip(keys, (np.sqrt(measurement), np.sqrt(between), share, float(weights @ x / weights.sum()), float(weights.sum() ** -0.5))))


def summarise_sessions(tracks: pd.DataFrame, options: SessionOptions = SessionOptions()) -> Sessions:
    """One summary row per group and session from the track table (:func:`fishnb.growth.tracks.track_lengths`).

    Columns: ``group, session, day, n_measurements, n_tracks, n_linked`` (tracks
    of more than one measurement), the statistics of :func:`summarise_lengths`
    and :func:`variance_components`, and ``in_fit`` (at least ``min_tracks`` tracks).  Each session draws its own
    random stream from ``(seed, group, day)``, so results do not depend on which other
    sessions are present.
    """
    rows, medians = [], []
    for (group, session), part in tracks.groupby(["group", "session"], sort=False):
        day = float(part["day"].iloc[0])
        rng = np.random.default_rng([options.seed, zlib.crc32(str(group).encode()), int(round(day * 1440))])
        summary, boot = summarise_lengths(part["length_mm"].to_numpy(), rng, options)
        summary.update(variance_components(part["length_mm"].to_numpy(), part.get("length_sd_mm", pd.Series(np.nan, index=part.index)).to_numpy()))
        counts = {"n_measurements": int(part["n_measurements"].sum()), "n_linked": int((part["n_measurements"] > 1).sum())}
        rows.append({"group": group, "session": session, "day": day, **counts, **summary})
        medians.append(boot)
    table = pd.DataFrame(rows)
    table["in_fit"] = table["n_tracks"] >= options.min_tracks
    order = np.lexsort((table["day"].to_numpy(), table["group"].to_numpy()))
    return Sessions(table.iloc[order].reset_index(drop=True), np.asarray(medians)[order])


def silverman_bandwidth_mm(lengths_mm) -> float:
    """Silverman's rule ``0.9 min(sd, IQR/1.34) n^(-1/5)`` (mm), at least 0.5 mm."""
    x = np.asarray(lengths_mm, float)
    spread = min(x.std(ddof=1) if len(x) > 1 else 0.0, np.subtract(*np.quantile(x, [0.75, 0.25])) / 1.34)
    return max(0.9 * spread * len(x) ** -0.2, 0.5)


def length_kde(lengths_mm, grid_mm, bandwidth_mm: float | None = None) -> np.ndarray:
    """Gaussian kernel density (1/mm) of the lengths on ``grid_mm``; bandwidth by Silverman's rule unless given."""
    x = np.asarray(lengths_mm, float)
    h = bandwidth_mm or silverman_bandwidth_mm(x)
    z = (np.asarray(grid_mm, float)[:, None] - x[None, :]) / h
    return np.exp(-0.5 * z**2).sum(1) / (len(x) * h * np.sqrt(2 * np.pi))
