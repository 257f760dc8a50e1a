"""Comparing the growth of two tanks or groups.

Groups are independent samples, so a difference ``b - a`` of two estimates
has variance ``sd_a^2 + sd_b^2``; with a normal approximation the 95 %
interval is ``d +- 1.96 sd`` and the two-sided p-value ``erfc(|z| / sqrt 2)``,
``z = d / sd``.  For the von Bertalanffy parameters the bootstrap draws of the
two groups give a second interval (percentiles of ``draw_b - draw_a``), which
does not assume normality - useful because ``L_inf`` is skewed when weakly
identified.  Rows for parameters a group cannot identify carry a note.

Quantities: the growth rate of the straight line (the most robust over
short spans), ``L_inf`` and ``k``, and the expected length at the last day
both groups were measured.
"""

import math

import numpy as np
import pandas as pd


def _row(quantity, name_a, name_b, value_a, sd_a, value_b, sd_b, draws=None, note=""):
    difference = value_b - value_a
    sd = math.hypot(sd_a, sd_b)
    z = difference / sd if sd > 0 else np.nan
    row = {
        "quantity": quantity, "group_a": name_a, "group_b": name_b, "value_a": value_a, "value_b": value_b,
        "difference": difference, "sd": sd, "ci95_low": difference - 1.96 * sd, "ci95_high": difference + 1.96 * sd,
        "z": z, "p_value": math.erfc(abs(z) / math.sqrt(2)) if np.isfinite(z) else np.nan,
        "boot_ci95_low": np.nan, "boot_ci95_high": np.nan, "note": note,
    }
    if draws is not None:
        ok = draws[np.isfinite(draws)]
        if len(ok) >= 10:
            row["boot_ci95_low"], row["boot_ci95_high"] = np.quantile(ok, [0.025, 0.975])
    return row


def _predicted(growth, day):
    fit = growth.von_bertalanffy if growth.model == "von_bertalanffy" else growth.linear
    mean, sd = fit.predict(np.array([day]))
    return float(mean[0]), float(sd[0])


def compare_pair(a, b) -> list[dict]:
    """Rows of :func:`compare_groups` for two :class:`fishnb.growth.analysis.GroupGrowth`."""
    rows = []
    if a.linear is not None and b.linear is not None:
        rows.append(_row("growth rate (mm/day)", a.group, b.group, a.linear.slope_mm_per_day, a.linear.slope_sd,
                         b.linear.slope_mm_per_day, b.linear.slope_sd))
    va, vb = a.von_bertalanffy, b.von_bertalanffy
    if va is not None and vb is not None:
        unclear = [g.group for g in (a, b) if not g.von_bertalanffy.identifiable]
        note = f"not identifiable in {', '.join(unclear)}: compare the growth rate instead" if unclear else ""
        for index, (quantity, name) in enumerate((("L_inf (mm)", "L_inf_mm"), ("k (1/day)", "k_per_day"))):
            draws = None
            if va.bootstrap is not None and vb.bootstrap is not None:
                m = min(len(va.bootstrap.draws), len(vb.bootstrap.draws))
                draws = vb.bootstrap.draws[:m, index] - va.bootstrap.draws[:m, index]
            rows.append(_row(quantity, a.group, b.group, getattr(va, name), va.sd[name], getattr(vb, name), vb.sd[name], draws, note))
    if a.model != "none" and b.model != "none":
        day = min(a.sessions.loc[a.sessions["in_fit"], "day"].max(), b.sessions.loc[b.sessions["in_fit"], "day"].max())
        rows.append(_row(f"length at day {day:.0f} (mm)", a.group, b.group, *_predicted(a, day), *_predicted(b, day)))
    return rows


def compare_groups(groups: dict, reference: str | None = None) -> pd.DataFrame:
    """Every group against ``reference`` (default: the first): one row per quantity and pair of groups."""
    names = list(groups)
    reference = reference or names[0]
    rows = [row for name in names if name != reference for row in compare_pair(groups[reference], groups[name])]
    return pd.DataFrame(rows)
