"""Anomaly flags, each with its reason in words.

Growth monitoring is worth doing because a problem shows in the lengths
before it shows in the fish (paper, Sec. 1).  Three signs, each a z-score
against the session's bootstrap standard errors (``|z| > z_threshold`` flags,
2.5 by default: about one false alarm in 80 sessions per sign):

* ``below_curve`` - the session's median lies below the length expected from
  the curve fitted to the *other* sessions (leave-one-out, so the session
  cannot pull the curve towards itself);
* ``shrinking`` - the median fell since the previous session (fish do not
  shrink: a measurement problem, or sick fish losing condition);
* ``widening_spread`` - the interquartile range grew since the previous
  session (z of the log ratio, as spreads change by factors; in a tank of one cohort the spread narrows as fish near their
  plateau: some fish stopped growing, or the measurements got noisier).
"""

from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd


@dataclass(frozen=True)
class Anomaly:
    group: str
    session: str
    kind: str
    z: float
    reason: str

    def as_dict(self) -> dict:
        return {**asdict(self), "z": round(float(self.z), 3)}


def _z(difference, *sds) -> float:
    sd = float(np.sqrt(sum(np.square(s) for s in sds)))
    return difference / sd if sd > 0 else np.nan


def find_anomalies(sessions: pd.DataFrame, z_threshold: float = 2.5) -> list[Anomaly]:
    """Flags for one group's sessions (by day): needs ``median_mm, median_se_mm, iqr_mm, log_iqr_se, in_fit``
    and the held-out ``expected_mm, expected_sd_mm`` (NaN where no curve)."""
    used = sessions[sessions["in_fit"]].reset_index(drop=True)
    flags = []
    for i, row in used.iterrows():
        where = (row["group"], row["session"])
        if np.isfinite(row["expected_mm"]):
            deficit = row["median_mm"] - row["expected_mm"]
            z = _z(deficit, row["median_se_mm"], row["expected_sd_mm"])
            if z < -z_threshold:
                flags.append(Anomaly(*where, "below_curve", z,
                    f"median {row['median_mm']:.1f} mm is {-deficit:.1f} mm below the {row['expected_mm']:.1f} +- "
                    f"{row['expected_sd_mm']:.1f} mm expected from the other sessions (z = {z:.1f}): the fish grow slower than "
                    "expected, or this session's lengths are biased (calibration, glass distance, filters)"))
        if i == 0:
            continue
        before = used.iloc[i - 1]
        change = row["median_mm"] - before["median_mm"]
        z = _z(change, row["median_se_mm"], before["median_se_mm"])
        if z < -z_threshold:
            flags.append(Anomaly(*where, "shrinking", z,
                f"median fell from {before['median_mm']:.1f} mm ({before['session']}) to {row['median_mm']:.1f} mm "
                f"({change:+.1f} mm, z = {z:.1f}): fish do not shrink - check the measurement (calibration, rig moved) "
                "or the fish's health"))
        if row["iqr_mm"] > 0 and before["iqr_mm"] > 0:
            z = _z(np.log(row["iqr_mm"] / before["iqr_mm"]), row["log_iqr_se"], before["log_iqr_se"])
            if z > z_threshold:
                flags.append(Anomaly(*where, "widening_spread", z,
                    f"spread (IQR) grew from {before['iqr_mm']:.1f} mm to {row['iqr_mm']:.1f} mm "
                    f"(x{row['iqr_mm'] / before['iqr_mm']:.2f}, z = {z:.1f}): some fish may have stopped growing, "
                    "or the measurements got noisier (check the filters)"))
    return flags
