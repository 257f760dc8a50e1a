"""A tank's population: individual von Bertalanffy growth over dated sessions.

Fish ``i`` has length ``L_i(t) = Linf_i (1 - exp(-k_i (t - t0_i)))`` (mm, ``t``
in days since the first session) with ``Linf_i = Linf exp(cv_L z)``,
``k_i = k exp(cv_k z')`` and ``t0_i = t0 + U(-spread/2, spread/2)`` (a mixed-age
tank).  Fish whose length leaves 15-80 mm during the sessions are redrawn
(the generator's limits, like ricefish in a home tank), so every individual
follows its curve exactly.  With a common ``k``, the median fish of the
population follows the curve of the median parameters, which is what
``meta.json`` reports as the truth to recover.
"""

from dataclasses import asdict, dataclass
from datetime import date, timedelta

import numpy as np
import pandas as pd

LENGTH_LIMITS_MM = (15.0, 80.0)


@dataclass(frozen=True)
class GrowthModel:
    """Population growth parameters (medians) and individual variation."""

    L_inf_mm: float = 75.0
    k_per_day: float = 0.015
    t0_day: float = -97.5
    L_inf_cv: float = 0.07
    k_cv: float = 0.12
    t0_spread_days: float = 165.0

    def as_dict(self) -> dict:
        return asdict(self)


def von_bertalanffy(t_day, L_inf_mm, k_per_day, t0_day) -> np.ndarray:
    """``L(t) = Linf (1 - exp(-k (t - t0)))``."""
    return np.asarray(L_inf_mm) * (1.0 - np.exp(-np.asarray(k_per_day) * (np.asarray(t_day, float) - np.asarray(t0_day))))


def session_days(sessions: int, days_between: float) -> np.ndarray:
    return np.arange(sessions) * float(days_between)


def session_dates(start: str, days: np.ndarray) -> list[str]:
    """ISO dates of the sessions, ``start`` being an ISO date."""
    first = date.fromisoformat(start)
    return [(first + timedelta(days=float(d))).isoformat() for d in days]


def draw_population(rng: np.random.Generator, n: int, model: GrowthModel, days: np.ndarray) -> pd.DataFrame:
    """``n`` fish: ``fish`` (``f000``...), ``L_inf_mm``, ``k_per_day``, ``t0_day``; redrawn until 15-80 mm on every day."""
    rows = []
    while len(rows) < n:
        m = 2 * (n - len(rows)) + 8
        L_inf = model.L_inf_mm * np.exp(model.L_inf_cv * rng.normal(size=m))
        k = model.k_per_day * np.exp(model.k_cv * rng.normal(size=m))
        t0 = model.t0_day + model.t0_spread_days * rng.uniform(-0.5, 0.5, m)
        lengths = von_bertalanffy(np.asarray(days)[None, :], L_inf[:, None], k[:, None], t0[:, None])
        ok = (lengths >= LENGTH_LIMITS_MM[0]).all(axis=1) & (lengths <= LENGTH_LIMITS_MM[1]).all(axis=1)
        rows += [(a, b, c) for a, b, c in zip(L_inf[ok], k[ok], t0[ok])]
    L_inf, k, t0 = np.asarray(rows[:n]).T
    return pd.DataFrame({"fish": [f"f{i:03d}" for i in range(n)], "L_inf_mm": L_inf, "k_per_day": k, "t0_day": t0})


def population_table(population: pd.DataFrame, days: np.ndarray, dates: list[str]) -> pd.DataFrame:
    """Long table ``fish, session, day, length_mm, L_inf_mm, k_per_day, t0_day`` (one row per fish and session)."""
    frames = []
    for day, when in zip(days, dates):
        frame = population.copy()
        frame.insert(1, "session", when)
        frame.insert(2, "day", float(day))
        frame.insert(3, "length_mm", von_bertalanffy(day, population.L_inf_mm, population.k_per_day, population.t0_day))
        frames.append(frame)
    return pd.concat(frames, ignore_index=True)
