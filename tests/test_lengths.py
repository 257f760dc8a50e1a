import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings

from fishnb.cli import main
from fishnb.formats.rig_file import save_rig
from fishnb.lengths import length_errors_by_depth
from fishnb.synth.keypoints import keypoint_table, random_fish_in_view
from tests.geometry_cases import SEEDS, rig_from_seed


def _case(tmp_path, seed, n_fish=30):
    rig = rig_from_seed(seed)
    points, lengths = random_fish_in_view(rig, np.random.default_rng(seed), n_fish)
    save_rig(rig, tmp_path / "rig.json")
    keypoint_table(rig, points).to_csv(tmp_path / "kp.csv", index=False)
    return rig, points, lengths


@settings(max_examples=10)
@given(SEEDS)
def test_cli_lengths_are_exact_on_noise_free_keypoints(tmp_path_factory, seed):
    tmp_path = tmp_path_factory.mktemp("lengths")
    rig, points, lengths = _case(tmp_path, seed)
    assert main(["lengths", "--rig", str(tmp_path / "rig.json"), "--keypoints", str(tmp_path / "kp.csv"), "--out", str(tmp_path / "out.csv")]) == 0
    out = pd.read_csv(tmp_path / "out.csv")
    assert list(out["fish"]) == [f"fish{i:03d}" for i in range(len(lengths))]
    assert np.abs(out["length_mm"].to_numpy() - lengths).max() < 1e-3
    np.testing.assert_allclose(out[["mouth_x", "mouth_y", "mouth_z"]].to_numpy(), points[:, 0], atol=1e-4)
    np.testing.assert_allclose(out[["caudal_fin_x", "caudal_fin_y", "caudal_fin_z"]].to_numpy(), points[:, 4], atol=1e-4)
    assert out["reprojection_px"].max() < 1e-6
    assert out["reason"].isna().all()


def test_unmeasurable_fish_keep_a_row_and_a_reason(tmp_path, capsys):
    _, _, lengths = _case(tmp_path, 3, n_fish=4)
    table = pd.read_csv(tmp_path / "kp.csv")
    table = table[~((table.fish == "fish001") & (table.keypoint == "caudal_fin"))]
    table.loc[(table.fish == "fish002") & (table.keypoint == "mouth"), ["u_left", "v_left"]] = np.nan
    # Pixels whose rays diverge: the right pixel far left of the left one.
    table.loc[(table.fish == "fish003") & (table.keypoint == "mouth"), "u_right"] = 4000.0
    table.to_csv(tmp_path / "kp.csv", index=False)
    assert main(["lengths", "--rig", str(tmp_path / "rig.json"), "--keypoints", str(tmp_path / "kp.csv"), "--out", str(tmp_path / "out.csv")]) == 0
    out = pd.read_csv(tmp_path / "out.csv").set_index("fish")
    assert len(out) == 4
    assert abs(out.loc["fish000", "length_mm"] - lengths[0]) < 1e-3
    assert out.loc["fish001", "reason"] == "no caudal_fin keypoint" and np.isnan(out.loc["fish001", "length_mm"])
    assert out.loc["fish002", "reason"] == "no mouth keypoint"
    assert "mouth: the two rays do not meet" in out.loc["fish003", "reason"]
    assert "1 of 4 fish measured" in capsys.readouterr().out


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda t: t.drop(columns="v_right"), "missing column(s) v_right"),
        (lambda t: t.assign(u_left=["12.5x"] + list(t.u_left[1:])), "line 2, column u_left: '12.5x' is not a number"),
        (lambda t: t.assign(keypoint=list(t.keypoint[:3]) + ["fin"] + list(t.keypoint[4:])), "line 5, column keypoint: 'fin' is not one of"),
        (lambda t: pd.concat([t, t.iloc[[1]]]), "has keypoint 'eye' twice"),
    ],
)
def test_bad_keypoint_files_name_the_line_and_column(tmp_path, capsys, edit, message):
    _case(tmp_path, 5, n_fish=2)
    table = pd.read_csv(tmp_path / "kp.csv", dtype=str)
    edit(table).to_csv(tmp_path / "kp.csv", index=False)
    status = main(["lengths", "--rig", str(tmp_path / "rig.json"), "--keypoints", str(tmp_path / "kp.csv"), "--out", str(tmp_path / "out.csv")])
    err = capsys.readouterr().err
    assert status == 2
    assert message in err and "kp.csv" in err
    assert "Traceback" not in err


def test_missing_files_are_reported(tmp_path, capsys):
    status = main(["lengths", "--rig", str(tmp_path / "no.json"), "--keypoints", str(tmp_path / "no.csv"), "--out", str(tmp_path / "o.csv")])
    err = capsys.readouterr().err
    assert status == 2 and "no.json" in err and "no such" in err


def test_timings_are_reported(tmp_path, capsys):
    _case(tmp_path, 6, n_fish=2)
    args = ["lengths", "--rig", str(tmp_path / "rig.json"), "--keypoints", str(tmp_path / "kp.csv"), "--out", str(tmp_path / "o.parquet")]
    assert main(args + ["--timings", "--timings-json", str(tmp_path / "t.json")]) == 0
    assert "triangulate" in capsys.readouterr().out
    assert set(pd.read_json(tmp_path / "t.json").columns) == {"read", "triangulate", "write"}
    assert len(pd.read_parquet(tmp_path / "o.parquet")) == 2


def test_length_errors_by_depth_is_zero_for_the_true_rig_and_not_for_the_in_air_model():
    rig = rig_from_seed(12)
    exact = length_errors_by_depth(rig, rig, depths_mm=(60.0, 300.0), n_fish=20)
    in_air = length_errors_by_depth(rig, rig.in_air(), depths_mm=(60.0, 300.0), n_fish=20)
    assert set(exact["depth_mm"]) == {60.0, 300.0} and len(exact) > 20
    assert exact["error_mm"].abs().max() < 1e-6
    # Without the glass, depth shrinks by about n_water: fish pointing into the tank come out short.
    assert in_air["error_pct"].median() < -1.0
