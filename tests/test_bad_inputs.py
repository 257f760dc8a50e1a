"""A table of bad inputs and output hazards, each refused as the README promises.

Every case runs ``fishnb`` in-process and must return status 2 with one
error line (``fishnb COMMAND: error: ...`` naming the file, field or
option) and no traceback, and leave the workspace as it was: the same
files with the same SHA-256, nothing added.  The classes: options
(argparse ranges), dates, images, rigs, side files, output paths and data
safety, growth tables.
"""

import hashlib
import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest

from fishnb.cli import main
from fishnb.detect.letterbox import Letterbox
from fishnb.formats.rig_file import load_rig
from fishnb.rig import rig_to_dict
from fishnb.synth.dataset import SynthOptions, synthesize
from fishnb.synth.keypoints import write_keypoint_sample
from fishnb.synth.rig import paper_rig
from tests.detect_cases import anchor_rows, constant_model, fish_truth

FORMATS = Path(__file__).parent / "data" / "formats"
GOOD_TABLE = "session,length_mm\n2025-03-03,40.5\n2025-03-03,42\n2025-03-17,44.0\n"


def _dataset_variants(ws: Path) -> None:
    """Copies of the small dataset ``ds``, each with one thing wrong."""
    ds = ws / "ds"
    left = next((ds / "images" / "left").iterdir())
    right = ds / "images" / "right" / left.name

    def variant(name, change):
        target = ws / name
        shutil.copytree(ds, target)
        change(target, target / left.relative_to(ds), target / right.relative_to(ds))

    data = left.read_bytes()
    variant("ds_trunc", lambda d, l, r: l.write_bytes(data[: len(data) // 2]))
    variant("ds_corrupt", lambda d, l, r: l.write_bytes(data[: len(data) // 2] + b"\xff" * 200 + data[len(data) // 2 + 200:]))
    variant("ds_same", lambda d, l, r: r.write_bytes(data))
    variant("ds_notimage", lambda d, l, r: l.write_bytes(b"not an image"))

    def shrink(d, l, r):
        for path in (l, r):
            cv2.imwrite(str(path), cv2.resize(cv2.imread(str(path)), (200, 160)))

    variant("ds_small", shrink)
    variant("ds_meta", lambda d, l, r: (d / "meta.json").write_text("{not json"))
    variant("ds_metapairs", lambda d, l, r: (d / "meta.json").write_text('{"pairs": 5}'))

    def bad_date(d, l, r):
        meta = json.loads((d / "meta.json").read_text())
        meta["pairs"][0]["session"] = "2025-3-3"
        (d / "meta.json").write_text(json.dumps(meta))

    variant("ds_metadate", bad_date)
    variant("ds_truthempty", lambda d, l, r: (d / "truth.csv").write_text(""))

    def bad_quality(d, l, r):
        truth = pd.read_csv(d / "truth.csv", keep_default_na=False)
        truth.loc[0, "quality_left"] = "great"
        truth.to_csv(d / "truth.csv", index=False)

    variant("ds_truthquality", bad_quality)
    variant("ds_norig", lambda d, l, r: (d / "rig.json").unlink())
    shutil.copy(left, ws / "left.jpg")
    shutil.copy(left, ws / "left_copy.jpg")
    (ws / "trunc.jpg").write_bytes(data[: len(data) // 2])


RIG_CHANGES = {
    "n_water_below_1": lambda d: d["port"].update(n_water=0.9),
    "n_air_above_glass": lambda d: d["port"].update(n_air=1.6),
    "indices_swapped": lambda d: d["port"].update(n_glass=1.333, n_water=1.5),
    "dist_nan": lambda d: d["cameras"]["left"].update(dist=[float("nan"), 0, 0, 0, 0]),
    "dist_inf": lambda d: d["cameras"]["right"].update(dist=[0, float("inf"), 0, 0, 0]),
    "dist_strings": lambda d: d["cameras"]["left"].update(dist=["a", "b", "c", "d", "e"]),
    "right_without_R": lambda d: d["cameras"]["right"].pop("R"),
    "right_without_t": lambda d: d["cameras"]["right"].pop("t"),
    "left_without_R": lambda d: d["cameras"]["left"].pop("R"),
    "zero_baseline": lambda d: d["cameras"]["right"].update(R=d["cameras"]["left"]["R"], t=[0.0, 0.0, 0.0]),
    "normal_facing_cameras": lambda d: d["port"].update(normal=[-v for v in d["port"]["normal"]]),
    "negative_focal": lambda d: d["cameras"]["left"]["K"][0].__setitem__(0, -1000.0),
    "K_strings": lambda d: d["cameras"]["left"].update(K="identity"),
    "not_a_rotation": lambda d: d["cameras"]["right"].update(R=[[1, 0, 0], [0, 1, 0], [0, 0, 2]]),
    "no_version": lambda d: d.pop("fishnb_rig"),
    "units_m": lambda d: d.update(units="m"),
    "negative_thickness": lambda d: d["port"].update(thickness=-1.0),
    "zero_size": lambda d: d["cameras"]["left"].update(size=[0, 100]),
    "zero_normal": lambda d: d["port"].update(normal=[0.0, 0.0, 0.0]),
}


def _rig_variants(ws: Path) -> None:
    (ws / "rigs").mkdir()
    for name, change in RIG_CHANGES.items():
        data = rig_to_dict(load_rig(ws / "rig.json"))
        change(data)
        (ws / "rigs" / f"{name}.json").write_text(json.dumps(data))
    (ws / "rigs" / "broken.json").write_text('{"fishnb_rig": 1, ')
    (ws / "rigs" / "rows.yml").write_text((FORMATS / "opencv_rig.yml").read_text().replace("rows: 3", "rows: 4", 1))


def _side_files(ws: Path) -> None:
    files = {
        "kp_empty.csv": "", "kp_wrongcol.csv": "fish,keypoint,u_left\na,mouth,1\n",
        "kp_nan.csv": "fish,keypoint,u_left,v_left,u_right,v_right\na,mouth,abc,1,2,3\n",
        "good.csv": GOOD_TABLE, "good_copy.csv": GOOD_TABLE, "absurd.csv": "session,length_mm\n2025-03-03,1e6\n2025-03-17,1e12\n",
        "badsession.csv": "session,length_mm\n2025-3-3,40\n", "spacesession.csv": "session,length_mm\n2025-03-03 10:00,40\n",
        "emptytable.csv": "", "nocolumns.csv": "a,b\n1,2\n", "foreign.csv": "a,b\n1,2\n", "afile.txt": "a file",
    }
    for name, text in files.items():
        (ws / name).write_text(text)
    (ws / "garbage.onnx").write_bytes(b"not a model")
    for folder in ("out", "adir", "gout_foreign"):
        (ws / folder).mkdir()
    (ws / "gout_foreign" / "report.md").write_text("my own notes")


@pytest.fixture(scope="module")
def ws(tmp_path_factory):
    """A workspace of good inputs (rig, keypoints, a one-pair dataset) and bad ones beside them."""
    root = tmp_path_factory.mktemp("bad_inputs")
    write_keypoint_sample(root, paper_rig(), n_fish=3, seed=1)
    synthesize(root / "ds", SynthOptions(scene="plain", pairs=1, seed=2, fish=(3, 4), image_format="jpg"), size=(306, 256), progress=False)
    _dataset_variants(root)
    _rig_variants(root)
    _side_files(root)
    return root


LENGTHS = ["lengths", "--rig", "{ws}/rig.json", "--keypoints", "{ws}/keypoints.csv"]
DETECT = ["detect", "{ws}/left.jpg", "--out", "{ws}/out/d.csv"]
SYNTH = ["synth", "--out", "{ws}/out/s", "--pairs", "1", "--size", "306x256"]
CALIBRATE = ["calibrate", "{ws}/adir", "--board", "9x6", "--square-mm", "20", "--glass-thickness-mm", "10", "--out", "{ws}/out/rig.json"]
GROWTH = ["growth", "{ws}/good.csv", "--out", "{ws}/out/g"]


def _measure(dataset: str, *extra: str) -> list[str]:
    return ["measure", "--pairs", f"{{ws}}/{dataset}", "--oracle-noise-px", "1", "--keypoint-model", "none", "--out", "{ws}/out/m.csv", *extra]


def _rig(name: str, fragment: str):
    return pytest.param([*LENGTHS[:2], f"{{ws}}/rigs/{name}", *LENGTHS[3:], "--out", "{ws}/out/l.csv"], fragment, id=f"rig-{name}")


CASES = [
    # ---- options: every numeric option has a range (argparse)
    pytest.param([*DETECT, "--batch", "0"], "argument --batch", id="detect-batch-0"),
    pytest.param([*DETECT, "--batch", "2.5"], "argument --batch", id="detect-batch-fraction"),
    pytest.param([*DETECT, "--conf", "2"], "argument --conf", id="detect-conf-2"),
    pytest.param([*DETECT, "--conf", "nan"], "argument --conf", id="detect-conf-nan"),
    pytest.param([*DETECT, "--iou", "nan"], "argument --iou", id="detect-iou-nan"),
    pytest.param([*DETECT, "--iou", "0"], "argument --iou", id="detect-iou-0"),
    pytest.param([*SYNTH, "--jpeg-quality", "500"], "argument --jpeg-quality", id="synth-jpeg-quality-500"),
    pytest.param([*SYNTH, "--jpeg-quality", "0"], "argument --jpeg-quality", id="synth-jpeg-quality-0"),
    pytest.param([*SYNTH, "--fps", "nan"], "argument --fps", id="synth-fps-nan"),
    pytest.param([*SYNTH, "--fps", "0"], "argument --fps", id="synth-fps-0"),
    pytest.param([*SYNTH, "--pairs", "0"], "argument --pairs", id="synth-pairs-0"),
    pytest.param([*SYNTH, "--sessions", "-1"], "argument --sessions", id="synth-sessions-negative"),
    pytest.param([*SYNTH, "--days-between", "inf"], "argument --days-between", id="synth-days-inf"),
    pytest.param([*SYNTH, "--noise-px", "-1"], "argument --noise-px", id="synth-noise-negative"),
    pytest.param([*SYNTH, "--fish", "0,5"], "argument --fish", id="synth-fish-0"),
    pytest.param([*SYNTH, "--fish", "5,3"], "argument --fish", id="synth-fish-reversed"),
    pytest.param([*SYNTH, "--fish", "1,100000"], "argument --fish", id="synth-fish-huge"),
    pytest.param([*SYNTH, "--size", "10x10"], "argument --size", id="synth-size-tiny"),
    pytest.param([*SYNTH, "--size", "wide"], "argument --size", id="synth-size-text"),
    pytest.param([*SYNTH, "--seed", "-1"], "argument --seed", id="synth-seed-negative"),
    pytest.param([*SYNTH, "--workers", "0"], "argument --workers", id="synth-workers-0"),
    pytest.param([*SYNTH, "--population", "-5"], "argument --population", id="synth-population-negative"),
    pytest.param([*SYNTH, "--frames", "0"], "argument --frames", id="synth-frames-0"),
    pytest.param([*SYNTH, "--scene", "forest"], "--scene must be one of", id="synth-scene-unknown"),
    pytest.param([*CALIBRATE, "--square-mm", "inf"], "argument --square-mm", id="calibrate-square-inf"),
    pytest.param([*CALIBRATE, "--square-mm", "0"], "argument --square-mm", id="calibrate-square-0"),
    pytest.param([*CALIBRATE, "--glass-thickness-mm", "-1"], "argument --glass-thickness-mm", id="calibrate-thickness-negative"),
    pytest.param([*CALIBRATE, "--n-glass", "0.9"], "argument --n-glass", id="calibrate-n-glass-below-1"),
    pytest.param([*CALIBRATE, "--n-water", "2"], "argument --n-water", id="calibrate-n-water-2"),
    pytest.param([*CALIBRATE, "--glass-distance-mm", "nan"], "argument --glass-distance-mm", id="calibrate-distance-nan"),
    pytest.param([*CALIBRATE[:3], "9x", *CALIBRATE[4:]], "--board", id="calibrate-board-garbled"),
    pytest.param(_measure("ds", "--oracle-noise-px", "-1"), "argument --oracle-noise-px", id="measure-noise-negative"),
    pytest.param(_measure("ds", "--max-reprojection-px", "0"), "argument --max-reprojection-px", id="measure-reprojection-0"),
    pytest.param(_measure("ds", "--conf", "0"), "argument --conf", id="measure-conf-0"),
    pytest.param(_measure("ds", "--filters", "Qu,Xy"), "unknown component", id="measure-filters-unknown"),
    pytest.param([*GROWTH, "--bootstrap", "5"], "argument --bootstrap", id="growth-bootstrap-5"),
    pytest.param([*GROWTH, "--min-angle", "100"], "argument --min-angle", id="growth-angle-100"),
    pytest.param([*GROWTH, "--max-turn-deg", "0"], "argument --max-turn-deg", id="growth-turn-0"),
    pytest.param([*GROWTH, "--anomaly-z", "nan"], "argument --anomaly-z", id="growth-anomaly-nan"),
    pytest.param([*GROWTH, "--max-gap", "-1"], "argument --max-gap", id="growth-gap-negative"),
    pytest.param([*GROWTH, "--min-tracks", "0"], "argument --min-tracks", id="growth-min-tracks-0"),
    pytest.param([*GROWTH, "--fit-bootstrap", "-1"], "argument --fit-bootstrap", id="growth-fit-bootstrap-negative"),
    pytest.param([*GROWTH, "--min-aspect", "inf"], "argument --min-aspect", id="growth-aspect-inf"),
    pytest.param([*GROWTH, "--max-step-mm", "-3"], "argument --max-step-mm", id="growth-step-negative"),
    pytest.param(["ablate", "{ws}/ds", "--out", "{ws}/out/a", "--seed", "1.5"], "argument --seed", id="ablate-seed-fraction"),
    # ---- dates, strictly ISO
    pytest.param([*SYNTH, "--start-date", "2025-13-01"], "argument --start-date", id="synth-date-month-13"),
    pytest.param([*SYNTH, "--start-date", "2025-02-30"], "argument --start-date", id="synth-date-feb-30"),
    pytest.param([*SYNTH, "--start-date", "20250303"], "argument --start-date", id="synth-date-basic-format"),
    pytest.param([*SYNTH, "--start-date", "yesterday"], "argument --start-date", id="synth-date-word"),
    pytest.param(_measure("ds", "--session", "03/03/2025"), "argument --session", id="measure-session-us-date"),
    pytest.param(_measure("ds", "--session", "2025-3-3"), "argument --session", id="measure-session-unpadded"),
    pytest.param(["growth", "{ws}/badsession.csv", "--out", "{ws}/out/g"], "badsession.csv, line 2, column session", id="growth-session-unpadded"),
    pytest.param(["growth", "{ws}/spacesession.csv", "--out", "{ws}/out/g"], "spacesession.csv, line 2, column session", id="growth-session-space"),
    # ---- images: decoded completely, left and right distinct, of the rig's size
    pytest.param(_measure("ds_trunc"), "ds_trunc/images/left", id="image-truncated-jpeg"),
    pytest.param(_measure("ds_corrupt"), "Corrupt JPEG data", id="image-corrupt-jpeg"),
    pytest.param(_measure("ds_same"), "the same picture as the left image", id="image-left-equals-right"),
    pytest.param(_measure("ds_small"), "the rig's left camera is 306x256", id="image-wrong-size"),
    pytest.param(_measure("ds_notimage"), "not a readable image", id="image-not-an-image"),
    pytest.param(["measure", "--rig", "{ws}/ds/rig.json", "--left", "{ws}/left.jpg", "--right", "{ws}/left.jpg", "--out", "{ws}/out/m.csv"],
                 "given twice as stereo image", id="image-same-file-twice"),
    pytest.param(["measure", "--rig", "{ws}/ds/rig.json", "--left", "{ws}/left.jpg", "--right", "{ws}/left_copy.jpg", "--out", "{ws}/out/m.csv"],
                 "the same file as", id="image-same-bytes-twice"),
    pytest.param(["detect", "{ws}/trunc.jpg", "--out", "{ws}/out/d.csv", "--keypoint-model", "none"], "trunc.jpg", id="detect-truncated-jpeg"),
    # ---- rigs: checked where they are loaded
    _rig("n_water_below_1.json", "n_water is 0.9"),
    _rig("n_air_above_glass.json", "n_air is 1.6"),
    _rig("indices_swapped.json", "n_water is 1.5"),
    _rig("dist_nan.json", "cameras.left.dist contains NaN"),
    _rig("dist_inf.json", "cameras.right.dist contains NaN or infinite"),
    _rig("dist_strings.json", "cameras.left.dist must be numbers"),
    _rig("right_without_R.json", "cameras.right has no 'R'"),
    _rig("right_without_t.json", "cameras.right has no 't'"),
    _rig("left_without_R.json", "cameras.left has no 'R'"),
    _rig("zero_baseline.json", "the two cameras sit at the same place"),
    _rig("normal_facing_cameras.json", "normal points back at the left camera"),
    _rig("negative_focal.json", "fx, fy > 0"),
    _rig("K_strings.json", "cameras.left.K must be numbers"),
    _rig("not_a_rotation.json", "not a rotation matrix"),
    _rig("no_version.json", "JSON without 'fishnb_rig'"),
    _rig("units_m.json", "units must be 'mm'"),
    _rig("negative_thickness.json", "thickness must be >= 0"),
    _rig("zero_size.json", "whole pixels"),
    _rig("zero_normal.json", "normal is the zero vector"),
    _rig("broken.json", "not valid JSON"),
    _rig("rows.yml", "'M1' has a data list that does not fill its rows x cols"),
    # ---- side files, named with the fix
    pytest.param(_measure("ds_meta"), "ds_meta/meta.json: not a dataset meta.json", id="meta-json-garbled"),
    pytest.param(_measure("ds_metapairs"), "ds_metapairs/meta.json: not a dataset meta.json", id="meta-json-pairs-not-a-list"),
    pytest.param(_measure("ds_metadate"), "ds_metadate/meta.json, pair", id="meta-json-bad-date"),
    pytest.param(_measure("ds_truthempty"), "ds_truthempty/truth.csv: not a readable truth table", id="truth-csv-empty"),
    pytest.param(_measure("ds_truthquality"), "column quality_left: 'great'", id="truth-csv-bad-quality"),
    pytest.param(_measure("ds_norig"), "no such rig file", id="dataset-without-rig"),
    pytest.param([*LENGTHS[:3], "--keypoints", "{ws}/kp_empty.csv", "--out", "{ws}/out/l.csv"], "kp_empty.csv", id="keypoints-empty"),
    pytest.param([*LENGTHS[:3], "--keypoints", "{ws}/kp_wrongcol.csv", "--out", "{ws}/out/l.csv"], "missing column(s)", id="keypoints-wrong-columns"),
    pytest.param([*LENGTHS[:3], "--keypoints", "{ws}/kp_nan.csv", "--out", "{ws}/out/l.csv"], "line 2, column u_left: 'abc' is not a number", id="keypoints-not-a-number"),
    pytest.param([*LENGTHS[:3], "--keypoints", "{ws}/nothing.csv", "--out", "{ws}/out/l.csv"], "nothing.csv", id="keypoints-missing"),
    pytest.param([*DETECT, "--model", "{ws}/garbage.onnx"], "garbage.onnx: onnxruntime cannot open", id="model-not-onnx"),
    pytest.param(["growth", "{ws}/emptytable.csv", "--out", "{ws}/out/g"], "emptytable.csv: the file is empty", id="growth-table-empty"),
    pytest.param(["growth", "{ws}/nocolumns.csv", "--out", "{ws}/out/g"], "missing column(s) session, length_mm", id="growth-table-no-columns"),
    # ---- output paths and data safety: refused before anything is written
    pytest.param([*LENGTHS, "--out", "{ws}/out"], "is not a regular file", id="out-is-a-folder"),
    pytest.param([*LENGTHS, "--out", "/dev/null"], "is not a regular file", id="out-is-a-device"),
    pytest.param([*LENGTHS, "--out", "{ws}/nowhere/l.csv"], "does not exist; create it first", id="out-parent-missing"),
    pytest.param([*LENGTHS, "--out", "{ws}/afile.txt/l.csv"], "is a file, not a folder", id="out-parent-is-a-file"),
    pytest.param([*LENGTHS, "--out", "{ws}/rig.json"], "is also an input", id="out-is-the-rig"),
    pytest.param([*LENGTHS, "--out", "{ws}/keypoints.csv"], "is also an input", id="out-is-the-keypoints"),
    pytest.param([*LENGTHS, "--out", "{ws}/foreign.csv"], "fishnb did not write it", id="out-is-a-foreign-file"),
    pytest.param([*LENGTHS, "--out", "{ws}/foreign.csv", "--overwrite"], "fishnb did not write it", id="out-foreign-even-with-overwrite"),
    pytest.param([*LENGTHS, "--out", "{ws}/out/l.csv", "--timings-json", "{ws}/out"], "is not a regular file", id="timings-json-is-a-folder"),
    pytest.param([*LENGTHS, "--out", "{ws}/out/l.csv", "--timings-json", "{ws}/rig.json"], "is also an input", id="timings-json-is-the-rig"),
    pytest.param([*LENGTHS, "--out", "{ws}/out/l.csv", "--viame", "{ws}/afile.txt"], "is not a folder", id="viame-is-a-file"),
    pytest.param(["detect", "{ws}/left.jpg", "--out", "{ws}/left.jpg"], "is also an input", id="detect-out-is-the-image"),
    pytest.param(_measure("ds")[:-2] + ["--out", "{ws}/ds/truth.csv"], "is part of the input", id="measure-out-is-truth-csv"),
    pytest.param(_measure("ds")[:-2] + ["--out", "{ws}/ds/rig.json"], "is part of the input", id="measure-out-is-the-dataset-rig"),
    pytest.param(_measure("ds")[:-2] + ["--out", "{ws}/foreign.csv", "--no-resume"], "fishnb did not write it", id="measure-no-resume-foreign"),
    pytest.param(["synth", "--out", "{ws}/afile.txt", "--pairs", "1"], "is not a folder", id="synth-out-is-a-file"),
    pytest.param(["synth", "--out", "{ws}/ds", "--keypoints-only"], "pass --overwrite", id="synth-keypoints-only-into-a-dataset"),
    pytest.param(["synth", "--out", "{ws}/ds", "--rig", "{ws}/ds/rig.json", "--pairs", "1", "--overwrite"], "an input of this run",
                 id="synth-overwrite-would-delete-its-rig"),
    pytest.param(["ablate", "{ws}/ds", "--out", "{ws}/ds", "--oracle-noise-px", "1"], "is also an input", id="ablate-out-is-the-dataset"),
    pytest.param(["growth", "{ws}/good.csv", "--out", "{ws}/good.csv"], "is not a folder", id="growth-out-is-the-table"),
    pytest.param(["growth", "{ws}/good.csv", "--out", "{ws}/gout_foreign"], "report.md: exists and fishnb did not write it", id="growth-out-holds-a-foreign-report"),
    pytest.param([*CALIBRATE[:-1], "{ws}/adir"], "is not a regular file", id="calibrate-out-is-a-folder"),
    pytest.param([*CALIBRATE[:-1], "{ws}/nowhere/rig.json"], "does not exist; create it first", id="calibrate-out-parent-missing"),
    pytest.param(["demo", "--out", "{ws}/afile.txt"], "is not a folder", id="demo-out-is-a-file"),
    # ---- growth tables
    pytest.param(["growth", "{ws}/good.csv", "{ws}/good.csv", "--out", "{ws}/out/g"], "given twice", id="growth-table-given-twice"),
    pytest.param(["growth", "{ws}/good.csv", "{ws}/good_copy.csv", "--out", "{ws}/out/g"], "the same file as", id="growth-same-table-two-names"),
    pytest.param(["growth", "{ws}/absurd.csv", "--out", "{ws}/out/g"], "length above 1000 mm", id="growth-only-absurd-lengths"),
]


def _snapshot(root: Path) -> dict:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(root.rglob("*")) if p.is_file()}


def test_the_table_is_large_enough():
    assert len(CASES) >= 80


@pytest.mark.parametrize("argv, fragment", CASES)
def test_bad_input_is_refused_in_one_line_and_changes_nothing(ws, capsys, argv, fragment):
    before = _snapshot(ws)
    status = main([arg.format(ws=ws) for arg in argv])
    err = capsys.readouterr().err
    errors = [line for line in err.splitlines() if "error:" in line]
    assert status == 2, err
    assert "Traceback" not in err and len(errors) == 1 and errors[0].startswith(f"fishnb {argv[0]}"), err
    assert fragment in errors[0]
    assert _snapshot(ws) == before


@pytest.mark.parametrize("command, metadata, fragment", [
    ("--model", {"names": "{0: 'fish'"}, "the model metadata 'names' is neither JSON nor a Python literal"),
    ("--keypoint-model", {"fishnb_topdown": "{broken"}, "its 'fishnb_topdown' metadata cannot be read"),
])
def test_model_metadata_that_cannot_be_read_names_the_file(ws, tmp_path, capsys, command, metadata, fragment):
    pytest.importorskip("onnx")
    model = tmp_path / "model.onnx"
    constant_model(model, anchor_rows(fish_truth(np.random.default_rng(0), 1), Letterbox.fit((2448, 2048), (1024, 1024))), metadata=metadata)
    assert main(["detect", str(ws / "left.jpg"), "--out", str(tmp_path / "d.csv"), command, str(model)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and fragment in err and str(model) in err
