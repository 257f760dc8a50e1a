import numpy as np
import pandas as pd
import pytest

from fishnb.cli import main
from fishnb.formats import load_rig, load_stereomorph_calibration, save_rig, save_stereomorph_calibration
from fishnb.rig import StereoRig
from tests.stereo_cases import small_dataset


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    return small_dataset(tmp_path_factory.mktemp("nobg"), "noBG", seed=8), small_dataset(tmp_path_factory.mktemp("wbg"), "wBG", seed=9)


def test_measure_a_folder_with_the_oracle(datasets, tmp_path, capsys):
    out = tmp_path / "m.csv"
    assert main(["measure", "--pairs", str(datasets[0]), "--oracle-noise-px", "1", "--filters", "Di", "--out", str(out)]) == 0
    rows = pd.read_csv(out)
    printed = capsys.readouterr().out
    assert "matched fish" in printed and "match" in printed  # summary and the timing breakdown
    assert set(rows["components"]) == {"Di"}
    assert (rows["status"] == "measured").sum() > 0
    dropped = rows[rows["status"] == "dropped"]
    assert dropped["reason"].str.startswith("Di:").all() and dropped["length_mm"].isna().all()
    # Every length has its standard error (the oracle's 1 px; the dataset's true rig counts as exact).
    measured = rows[rows["status"] == "measured"]
    assert (measured["length_sd_mm"] > 0).all() and (rows["length_sd_rig_mm"].dropna() == 0).all()


def test_measure_takes_a_stereomorph_calibration(datasets, tmp_path, capsys):
    # The dataset's rig as StereoMorph's two DLTs: measure reads them as the pinhole cameras they are, in air (StereoRig.from_dlt).
    calibration = tmp_path / "H1_cal.txt"
    save_stereomorph_calibration(load_rig(datasets[0] / "rig.json"), calibration)
    pinhole = tmp_path / "pinhole.json"
    save_rig(StereoRig.from_dlt(load_stereomorph_calibration(calibration)), pinhole)
    tables = []
    for rig in (calibration, pinhole):
        out = tmp_path / f"{rig.stem}.csv"
        assert main(["measure", "--pairs", str(datasets[0]), "--rig", str(rig), "--oracle-noise-px", "0", "--filters", "none", "--out", str(out)]) == 0
        tables.append(pd.read_csv(out))
    capsys.readouterr()
    assert (tables[0]["status"] == "measured").sum() > 0
    pd.testing.assert_frame_equal(tables[0], tables[1])


def test_the_oracle_needs_a_dataset_folder(datasets, tmp_path):
    folder = datasets[1]
    left = sorted((folder / "images" / "left").iterdir())[0]
    right = folder / "images" / "right" / left.name
    out = tmp_path / "one.parquet"
    args = ["measure", "--rig", str(folder / "rig.json"), "--left", str(left), "--right", str(right), "--out", str(out), "--session", "2026-05-01", "--oracle-noise-px", "0"]
    # The oracle needs truth.csv, which only a dataset folder has.
    assert main(args) == 2
    assert not out.exists()


def test_measure_reports_bad_arguments(tmp_path, capsys):
    assert main(["measure", "--out", str(tmp_path / "x.csv")]) == 2
    assert "--pairs" in capsys.readouterr().err
    assert main(["measure", "--pairs", str(tmp_path), "--out", str(tmp_path / "x.csv"), "--filters", "Qu,Xy", "--oracle-noise-px", "1"]) == 2
    assert "unknown component(s) Xy" in capsys.readouterr().err


def test_ablate_writes_the_eight_combinations_per_scene(datasets, tmp_path):
    out = tmp_path / "abl"
    assert main(["ablate", *map(str, datasets), "--oracle-noise-px", "1", "--out", str(out)]) == 0
    table = pd.read_csv(out / "ablation.csv")
    assert list(table.columns[:8]) == ["scene", "Kp", "Qu", "Te", "Di", "bad_match_pct", "rmse_mm", "n_measured"]
    assert sorted(table["scene"].unique()) == ["noBG", "wBG"]
    # The oracle has no keypoint stage: the Kp rows are those without it only.
    assert len(table) == 16 and not table.duplicated(["scene", "Qu", "Te", "Di"]).any() and not table["Kp"].any()
    # Filters only remove fish.
    for scene, part in table.groupby("scene"):
        none = part[~part.Qu & ~part.Te & ~part.Di]["n_measured"].iloc[0]
        assert (part["n_measured"] <= none).all()
    for name in ("ablation_bad_matches.png", "ablation_rmse.png", "timings.json", "measurements.csv", "quality_confusion.csv"):
        assert (out / name).is_file()
    # The rates are the counts of fish normalised per predicted column, scene by scene, in the same layout.
    rates, counts = (pd.read_csv(out / f"{name}.csv", index_col=0) for name in ("quality_confusion", "quality_confusion_counts"))
    assert rates.index.equals(counts.index) and list(rates.columns) == list(counts.columns) == ["low", "medium", "high", "scene"]
    for scene, part in counts.groupby("scene"):
        fish = part.drop(columns="scene")
        np.testing.assert_allclose(rates[rates.scene == scene].drop(columns="scene"), fish / fish.sum().replace(0, np.nan))
    rows = pd.read_csv(out / "measurements.csv")
    assert {"length_sd_mm", "true_length_mm", "good_match"} <= set(rows.columns)
    assert (rows.loc[rows["status"] == "measured", "length_sd_mm"] > 0).all()
