"""`fishnb demo` - the README's first command - runs end to end on the embedded sample."""

import json
from pathlib import Path

import pandas as pd
import pytest

from fishnb.cli import main


@pytest.mark.slow
def test_demo_runs_end_to_end(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "fishnb demo done" in printed and "network" in printed  # summary and stage timings
    lengths = pd.read_csv(out / "lengths.csv")
    truth = pd.read_csv(Path(__file__).parents[1] / "data" / "sample" / "lengths_true.csv").set_index("fish")["length_mm"]
    assert (lengths.set_index("fish")["length_mm"] - truth).abs().max() < 1e-3
    ablation = pd.read_csv(out / "ablation" / "ablation.csv")
    assert len(ablation) == 32 and set(ablation["scene"]) == {"noBG", "wBG"} and set(ablation["Kp"]) == {False, True}
    assert (out / "ablation" / "ablation_rmse.png").is_file()
    sessions = pd.read_csv(out / "sessions_measurements.csv")
    assert sessions["session"].nunique() == 5
    fit = json.loads((out / "growth" / "growth_fit.json").read_text())
    assert {"L_inf_mm", "k_per_day", "t0_day", "L_inf_mm_sd", "k_per_day_sd", "t0_day_sd"} <= set(fit)
    timings = json.loads((out / "timings.json").read_text())
    assert timings["network"]["calls"] == 44 and timings["keypoints network"]["calls"] == 44  # 4 scene pairs + 40 session pairs
    check = pd.read_csv(out / "growth" / "sessions_vs_truth.csv")
    assert len(check) == 5 and check["true_median_mm"].notna().all()


def test_growth_headline_says_how_many_sessions_went_into_the_fit_and_what_the_interval_is():
    from fishnb.cli.demo import growth_headline

    line = growth_headline({"model": "linear", "n_sessions": 3, "n_sessions_total": 5, "span_days": 28.0,
                             "linear_slope_mm_per_day": 0.1, "linear_slope_mm_per_day_sd": 0.01})
    assert "3 of 5 sessions in the fit, over 28 days" in line and "one standard error" in line
    none = growth_headline({"model": None, "n_sessions": 0, "n_sessions_total": 4, "span_days": 0.0, "growth_warnings": []})
    assert "0 of 4 sessions in the fit" in none and "no curve fitted" in none and "days" not in none
