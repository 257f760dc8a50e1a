"""`fishnb growth`: outputs, group comparison and bad input, end to end."""

import json

import pandas as pd
import pytest

from fishnb.cli import main
from fishnb.growth import simulate_sessions
from fishnb.synth.population import GrowthModel

COHORT = GrowthModel(t0_day=-40.0, t0_spread_days=30.0)


@pytest.fixture(scope="module")
def tables(tmp_path_factory):
    folder = tmp_path_factory.mktemp("growth")
    paths = []
    for name, model, seed in (("tankA", COHORT, 2), ("tankB", GrowthModel(L_inf_mm=60.0, t0_day=-40.0, t0_spread_days=30.0), 3)):
        table, _ = simulate_sessions(model, sessions=6, seed=seed)
        paths.append(folder / f"{name}.csv")
        table.to_csv(paths[-1], index=False)
    return paths


def test_growth_writes_fit_sessions_figures_and_report(tables, tmp_path, capsys):
    assert main(["growth", str(tables[0]), "--out", str(tmp_path), "--bootstrap", "300"]) == 0
    printed = capsys.readouterr().out
    assert "von Bertalanffy: L_inf" in printed and "linear:" in printed and "fitting growth curves" in printed
    fit = json.loads((tmp_path / "growth_fit.json").read_text())
    for key in ("L_inf_mm", "k_per_day", "t0_day", "L_inf_mm_sd", "k_per_day_sd", "t0_day_sd", "model", "n_sessions",
                "covariance", "correlation", "corr_L_inf_k", "linear_slope_mm_per_day", "anomalies", "warnings"):
        assert key in fit, key
    assert fit["n_sessions"] == 6 and fit["first_session"] == "2025-03-03"
    if fit["model"] == "von_bertalanffy":
        assert abs(fit["L_inf_mm"] - COHORT.L_inf_mm) < 2.5 * fit["L_inf_mm_sd"]
    sessions = pd.read_csv(tmp_path / "sessions.csv")
    assert len(sessions) == 6 and {"median_mm", "median_ci_low_mm", "trimmed_mean_mm", "n_tracks", "expected_mm"} <= set(sessions.columns)
    for name in ("tracks.csv", "growth_curve.png", "distributions.png", "report.md"):
        assert (tmp_path / name).stat().st_size > 0, name
    assert "![Growth curve](growth_curve.png)" in (tmp_path / "report.md").read_text()


def test_one_group_per_file_is_compared(tables, tmp_path):
    assert main(["growth", *map(str, tables), "--group", "file", "--out", str(tmp_path), "--bootstrap", "200", "--no-link"]) == 0
    fit = json.loads((tmp_path / "growth_fit.json").read_text())
    assert set(fit["groups"]) == {"tankA", "tankB"} and fit["scope"] == "all groups pooled"
    length = [row for row in fit["comparison"] if row["quantity"].startswith("length at day")][0]
    assert length["group_b"] == "tankB" and length["ci95_high"] < 0
    assert fit["tracking"]["link"] is False


@pytest.mark.parametrize("make, message", [
    (lambda p: p, "no such measurement table"),
    (lambda p: (p.write_text("session,length\n2025-03-03,4\n"), p)[1], "missing column(s) length_mm"),
    (lambda p: (p.write_text("session,length_mm\n3 March,4\n"), p)[1], "line 2, column session"),
])
def test_bad_input_exits_2_with_a_message(tmp_path, capsys, make, message):
    path = make(tmp_path / "bad.csv")
    assert main(["growth", str(path), "--out", str(tmp_path / "out")]) == 2
    assert message in capsys.readouterr().err


def test_filters_that_leave_nothing_say_so(tables, tmp_path, capsys):
    assert main(["growth", str(tables[0]), "--out", str(tmp_path), "--min-aspect", "100"]) == 2
    assert "no measurement passes the filters" in capsys.readouterr().err


def test_too_few_fish_for_a_curve_still_writes_a_report(tables, tmp_path, capsys):
    assert main(["growth", str(tables[0]), "--out", str(tmp_path), "--min-angle", "88", "--bootstrap", "100"]) == 0
    fit = json.loads((tmp_path / "growth_fit.json").read_text())
    assert fit["model"] in ("none", "linear") and fit["warnings"]
    assert (tmp_path / "report.md").exists()


def test_a_minimal_table_of_session_and_length_is_enough(tables, tmp_path):
    full = pd.read_csv(tables[0])
    minimal = full.loc[full["status"] == "measured", ["session", "length_mm"]]
    minimal.to_csv(tmp_path / "minimal.csv", index=False)
    assert main(["growth", str(tmp_path / "minimal.csv"), "--out", str(tmp_path / "out"), "--bootstrap", "200"]) == 0
    fit = json.loads((tmp_path / "out" / "growth_fit.json").read_text())
    assert fit["n_tracks"] == len(minimal) and fit["n_sessions"] == 6 and fit["linear_slope_mm_per_day"] > 0


def test_absurd_lengths_are_outliers_counted_with_their_reason(tables, tmp_path, capsys):
    table = pd.read_csv(tables[0])
    table.loc[table.index[table["status"] == "measured"][:2], "length_mm"] = [1e6, 1e12]
    table.to_csv(tmp_path / "absurd.csv", index=False)
    assert main(["growth", str(tmp_path / "absurd.csv"), "--out", str(tmp_path / "out"), "--bootstrap", "100", "--fit-bootstrap", "20"]) == 0
    reason = "length above 1000 mm (an outlier: wrong units or a wrong match)"
    assert json.loads((tmp_path / "out" / "growth_fit.json").read_text())["not_measured"][reason] == 2
    assert f"not measured: {reason}: 2" in capsys.readouterr().out
