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
