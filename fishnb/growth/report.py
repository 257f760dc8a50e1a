"""A growth analysis in words and tables: ``growth_fit.json``, ``sessions.csv``, ``tracks.csv``, ``report.md``
(written with the figures by :func:`fishnb.results.write_growth_outputs`).

``growth_fit.json`` (``fishnb_growth: 1``) holds, for the whole table (groups
pooled when there are several): ``model`` (the one to believe:
``von_bertalanffy`` when identifiable, else ``linear``), ``L_inf_mm``,
``k_per_day``, ``t0_day`` (days since ``first_session``) with ``_sd`` each
(Gauss-Newton, scaled by ``sigma_scale``), ``covariance``, ``correlation``,
``corr_L_inf_k``, ``bootstrap`` (refit sds and 95 % intervals),
``linear_slope_mm_per_day`` (+ ``_sd``) and the ``linear`` fit, ``n_sessions``,
``spread`` (the median over the fitted sessions of the measurement error and
the real size variation between fish, and the share of the variance that is
measurement error, :func:`fishnb.growth.sessions.variance_components`),
``filtered_sessions`` (sessions whose every measurement the filters removed),
``anomalies`` and ``warnings`` in words; per group the same under ``groups``
and the differences under ``comparison``.
"""

import math
import numpy as np
import pandas as pd

from fishnb.growth.fit import PARAMETERS

__all__ = ["OUTPUT_FILES", "fit_lines", "growth_fit_dict", "report_markdown", "sessions_table", "summary_lines"]


FORMAT_VERSION = 1
SPREAD_COLUMNS = ("measurement_sd_mm", "between_fish_sd_mm", "measurement_share")


def _clean(value):
    """JSON-safe: numpy scalars to Python, NaN/inf to None."""
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_clean(v) for v in value]
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer, int)):
        return int(value)
    if isinstance(value, (np.floating, float)):
        return float(value) if math.isfinite(value) else None
    return value


def group_fields(growth) -> dict:
    """The fit of one :class:`fishnb.growth.analysis.GroupGrowth` as flat JSON fields."""
    sessions = growth.sessions
    used = sessions[sessions["in_fit"]]
    out = {
        "model": growth.model, "n_sessions": len(used), "n_sessions_total": len(sessions),
        "span_days": float(np.ptp(used["day"])) if len(used) else 0.0,
        "n_tracks": int(sessions["n_tracks"].sum()), "n_measurements": int(sessions["n_measurements"].sum()),
    }
    vb = growth.von_bertalanffy
    for name in PARAMETERS:
        out[name] = getattr(vb, name) if vb else None
        out[f"{name}_sd"] = vb.sd[name] if vb else None
    if vb:
        out.update({
            "identifiable": vb.identifiable, "converged": vb.converged, "corr_L_inf_k": vb.correlation[0, 1],
            "covariance": {"parameters": list(PARAMETERS), "matrix": vb.covariance},
            "correlation": {"parameters": list(PARAMETERS), "matrix": vb.correlation},
            "chi2": vb.chi2, "dof": vb.dof, "sigma_scale": vb.sigma_scale,
            "bootstrap": vb.bootstrap.summary() if vb.bootstrap else None,
        })
    line = growth.linear
    out["linear_slope_mm_per_day"] = line.slope_mm_per_day if line else None
    out["linear_slope_mm_per_day_sd"] = line.slope_sd if line else None
    out["linear"] = None if line is None else {
        "intercept_mm": line.intercept_mm, "intercept_mm_sd": math.sqrt(line.covariance[0, 0]),
        "slope_mm_per_day": line.slope_mm_per_day, "slope_mm_per_day_sd": line.slope_sd,
        "chi2": line.chi2, "dof": line.dof, "sigma_scale": line.sigma_scale,
    }
    out["spread"] = {name: float(used[name].median()) if len(used) else None for name in SPREAD_COLUMNS}
    out["anomalies"] = [a.as_dict() for a in growth.anomalies]
    out["warnings"] = list(growth.warnings)
    return out


def growth_fit_dict(analysis) -> dict:
    """Everything ``growth_fit.json`` holds (see the module docstring)."""
    options = analysis.options
    out = {
        "fishnb_growth": FORMAT_VERSION, "scope": analysis.overall.group, "first_session": analysis.first_session,
        "time": "days since the first session", **group_fields(analysis.overall),
        "rows": analysis.n_rows, "measured_rows": analysis.n_measured, "not_measured": analysis.not_measured, "filtered_out": analysis.filtered_out,
        "filtered_sessions": analysis.filtered_sessions,
        "filters": options.filters.as_dict(), "tracking": options.tracks.as_dict(), "sessions_options": options.sessions.as_dict(),
        "fit_bootstrap": options.fit_bootstrap, "absolute_sigma": options.absolute_sigma,
    }
    if len(analysis.groups) > 1:
        out["anomalies"] = [a.as_dict() for a in analysis.anomalies]
        out["groups"] = {name: group_fields(g) for name, g in analysis.groups.items()}
        out["comparison"] = analysis.comparison.to_dict("records")
    return _clean(out)


def sessions_table(analysis) -> pd.DataFrame:
    """Per-session summary of every group, with the held-out expectation and the anomaly kinds flagged."""
    frames = []
    for growth in analysis.groups.values():
        table = growth.sessions.copy()
        kinds = {}
        for a in growth.anomalies:
            kinds.setdefault(a.session, []).append(a.kind)
        table["anomalies"] = table["session"].map(lambda s: ";".join(kinds.get(s, [])))
        frames.append(table)
    return pd.concat(frames, ignore_index=True)


def _fmt(value, sd, digits) -> str:
    if value is None or not np.isfinite(value):
        return "n/a"
    return f"{value:.{digits}f} +- {sd:.{digits}f}" if sd is not None and np.isfinite(sd) else f"{value:.{digits}f}"


def _spread_text(row) -> str:
    """How much of a session's spread is measurement error, in words (empty without measurement errors)."""
    if not np.isfinite(row.measurement_share):
        return ""
    return (f"; spread: fish differ by {row.between_fish_sd_mm:.1f} mm (sd), measurement error {row.measurement_sd_mm:.1f} mm "
            f"({100 * row.measurement_share:.0f} % of the variance)")


def fit_lines(growth, indent: str = "") -> list[str]:
    """The fits of one group in a few readable lines."""
    lines = []
    vb, line = growth.von_bertalanffy, growth.linear
    if vb is not None:
        sd = vb.sd
        lines.append(
            f"{indent}von Bertalanffy: L_inf = {_fmt(vb.L_inf_mm, sd['L_inf_mm'], 1)} mm, k = {_fmt(vb.k_per_day, sd['k_per_day'], 4)} /day, "
            f"t0 = {_fmt(vb.t0_day, sd['t0_day'], 1)} day (corr L_inf,k {vb.correlation[0, 1]:+.2f})"
            + ("" if vb.identifiable else "  [not identifiable]")
        )
    if line is not None:
        lines.append(f"{indent}linear: {_fmt(line.slope_mm_per_day, line.slope_sd, 3)} mm/day ({line.slope_mm_per_day * 30:.1f} mm per 30 days)")
    lines.append(f"{indent}model: {growth.model}")
    lines += [f"{indent}warning: {w}" for w in growth.warnings]
    lines += [f"{indent}ANOMALY {a.session} {a.kind}: {a.reason}" for a in growth.anomalies]
    return lines


def _median_interval(analysis) -> str:
    """What the session medians' intervals are, at the level the analysis used (``options.sessions.ci``)."""
    return f"{100 * analysis.options.sessions.ci:g} % bootstrap interval"


def summary_lines(analysis) -> list[str]:
    """A readable printed summary of an analysis."""
    removed = ", ".join(f"{k} {v}" for k, v in analysis.filtered_out.items() if v) or "none"
    skipped = "".join(f"; not measured: {reason}: {n}" for reason, n in analysis.not_measured.items())
    tracks = analysis.tracks
    lines = [
        f"{analysis.n_rows} rows, {analysis.n_measured} measured{skipped}; filters removed {removed}; {len(analysis.measurements)} used",
        f"tracks: {len(tracks)} ({int((tracks['n_measurements'] > 1).sum())} linked over several frames, "
        f"{int((tracks['n_measurements'] == 1).sum())} single measurements)",
    ]
    lines += [f"session {s}: the filters removed all {n} measured rows: no tracks, left out" for s, n in analysis.filtered_sessions.items()]
    ci = _median_interval(analysis)
    for name, growth in analysis.groups.items():
        if len(analysis.groups) > 1:
            lines.append(f"group {name}:")
        indent = "  " if len(analysis.groups) > 1 else ""
        fitted = int(growth.sessions["in_fit"].sum())
        lines.append(f"{indent}{len(growth.sessions)} sessions with tracks, {fitted} fitted (median length, {ci}, IQR):")
        for row in growth.sessions.itertuples():
            lines.append(f"{indent}{row.session} (day {row.day:.0f}): {row.n_tracks} tracks, median {row.median_mm:.1f} mm "
                         f"[{row.median_ci_low_mm:.1f}, {row.median_ci_high_mm:.1f}], IQR {row.iqr_mm:.1f} mm" + _spread_text(row) + ("" if row.in_fit else "  (not fitted)"))
        lines += fit_lines(growth, indent)
    if len(analysis.groups) > 1:
        lines.append(f"{analysis.overall.group}:")
        lines += fit_lines(analysis.overall, "  ")
        for row in analysis.comparison.itertuples():
            lines.append(f"{row.group_b} - {row.group_a}, {row.quantity}: {row.difference:+.4g} [{row.ci95_low:+.4g}, {row.ci95_high:+.4g}] "
                         f"(p = {row.p_value:.3g}){'  ' + row.note if row.note else ''}")
    return lines


def _markdown_table(table: pd.DataFrame, digits: int = 2) -> str:
    def cell(value):
        return f"{value:.{digits}f}" if isinstance(value, (float, np.floating)) else str(value)

    header = "| " + " | ".join(table.columns) + " |\n|" + " --- |" * len(table.columns) + "\n"
    return header + "".join("| " + " | ".join(cell(v) for v in row) + " |\n" for row in table.itertuples(index=False))


SESSION_REPORT_COLUMNS = ["group", "session", "day", "n_tracks", "median_mm", "median_ci_low_mm", "median_ci_high_mm",
                          "trimmed_mean_mm", "iqr_mm", "between_fish_sd_mm", "measurement_sd_mm", "expected_mm", "anomalies"]


def report_markdown(analysis, figures: dict) -> str:
    """A short Markdown report: data, fits, anomalies, sessions, figures (``figures`` maps a title to a file name)."""
    parts = ["# Growth statistics\n", "Produced by `fishnb growth`. Lengths are medians over tracks (one per fish seen in a clip); "
             f"the intervals of the session medians are {_median_interval(analysis)}s, those of the differences between groups "
             "95 % (normal approximation); +- values are one standard deviation. Where the measurements carry their "
             "standard errors, `between_fish_sd_mm` is the real size variation between the fish of a session and "
             "`measurement_sd_mm` the typical measurement error of a track's length (the two add in quadrature to the spread).\n",
             "## Summary\n", "```"]
    parts += summary_lines(analysis) + ["```\n"]
    if analysis.anomalies:
        parts.append("## Anomalies\n")
        parts += [f"- **{a.group} {a.session}, {a.kind}**: {a.reason}" for a in analysis.anomalies] + [""]
    parts += ["## Sessions\n", _markdown_table(sessions_table(analysis)[SESSION_REPORT_COLUMNS]), ""]
    if analysis.comparison is not None and len(analysis.comparison):
        columns = ["quantity", "group_a", "group_b", "difference", "ci95_low", "ci95_high", "p_value", "note"]
        parts += ["## Group comparison\n", _markdown_table(analysis.comparison[columns], 4), ""]
    for title, name in figures.items():
        parts += [f"## {title}\n", f"![{title}]({name})\n"]
    return "\n".join(parts)


OUTPUT_FILES = ("growth_fit.json", "sessions.csv", "tracks.csv", "growth_curve.png", "distributions.png", "parameters.png", "report.md")
