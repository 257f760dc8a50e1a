"""Output safety (fishnb.output): atomic writes, records, --overwrite, resume that knows what it resumes, the lock."""

import errno
import json
import os
import shutil
import signal

import cv2
import pandas as pd
import pytest

from fishnb import output
from fishnb.cli import main
from fishnb.detect.oracle import OracleDetector
from fishnb.errors import FishnbInputError
from fishnb.synth.dataset import SynthOptions, synthesize


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    """A three-pair dataset ``a`` and its copy ``b`` with one right image re-encoded (same pair names, other files)."""
    root = tmp_path_factory.mktemp("resume")
    synthesize(root / "a", SynthOptions(scene="plain", pairs=3, seed=5, fish=(4, 6), image_format="jpg"), size=(306, 256), progress=False)
    shutil.copytree(root / "a", root / "b")
    image = next((root / "b" / "images" / "right").iterdir())
    cv2.imwrite(str(image), cv2.imread(str(image)), [cv2.IMWRITE_JPEG_QUALITY, 60])
    return root


def _measure(dataset, out, *extra):
    return main(["measure", "--pairs", str(dataset), "--oracle-noise-px", "1", "--keypoint-model", "none", "--out", str(out), *extra])


def _lengths(tmp_path, *extra):
    kp = tmp_path / "kp"
    if not kp.exists():
        assert main(["synth", "--out", str(kp), "--keypoints-only", "--fish", "3,3"]) == 0
    return main(["lengths", "--rig", str(kp / "rig.json"), "--keypoints", str(kp / "keypoints.csv"), *extra])


# ---------------------------------------------------------------- atomic writes


@pytest.mark.parametrize("failure", [OSError(errno.ENOSPC, "No space left on device"), KeyboardInterrupt()])
def test_a_failed_write_leaves_the_old_file_whole_and_no_temporary(tmp_path, failure):
    target = output.write_text(tmp_path / "t.txt", "old")
    with pytest.raises(FishnbInputError if isinstance(failure, OSError) else KeyboardInterrupt) as err, output.atomic_path(target) as temp:
        temp.write_text("half of the new")
        raise failure
    assert target.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["t.txt"]
    if isinstance(failure, OSError):
        assert "No space left on device" in str(err.value) and "nothing there was replaced" in str(err.value)


def test_a_full_disk_on_the_command_line_is_one_line_and_keeps_the_old_output(tmp_path, monkeypatch, capsys):
    out = tmp_path / "l.csv"
    assert _lengths(tmp_path, "--out", str(out)) == 0
    before = out.read_bytes()

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(pd.DataFrame, "to_csv", full)
    assert _lengths(tmp_path, "--out", str(out)) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "No space left on device" in err[0] and "Traceback" not in err[0]
    assert out.read_bytes() == before


def test_a_place_fishnb_may_not_write_is_refused_before_the_work(tmp_path, monkeypatch, capsys):
    real_open = os.open

    def read_only(path, flags, *args):
        if output.TEMP_MARK in str(path):
            raise PermissionError(errno.EACCES, "Permission denied")
        return real_open(path, flags, *args)

    monkeypatch.setattr(os, "open", read_only)
    argv = ["calibrate", str(tmp_path / "no-such-folder"), "--board", "9x6", "--square-mm", "20", "--glass-thickness-mm", "10"]
    assert main([*argv, "--out", str(tmp_path / "rig.json")]) == 2
    err = capsys.readouterr().err
    assert "cannot write in" in err and "Permission denied" in err and "no-such-folder" not in err  # checked before the calibration
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------- existing outputs


def test_same_settings_make_the_output_again_other_settings_need_overwrite(tmp_path, capsys):
    out = tmp_path / "l.csv"
    assert _lengths(tmp_path, "--out", str(out)) == 0
    record = json.loads((tmp_path / "l.csv.fishnb.json").read_text())
    assert record["command"] == "fishnb lengths" and set(record["inputs"]) == {"rig", "keypoints"} and record["complete"]
    assert _lengths(tmp_path, "--out", str(out)) == 0
    capsys.readouterr()
    assert _lengths(tmp_path, "--out", str(out), "--refine") == 2
    assert "refine false -> true" in capsys.readouterr().err
    assert _lengths(tmp_path, "--out", str(out), "--refine", "--overwrite") == 0
    assert json.loads((tmp_path / "l.csv.fishnb.json").read_text())["settings"]["refine"] is True


def test_a_changed_input_is_noticed(tmp_path, capsys):
    out = tmp_path / "l.csv"
    assert _lengths(tmp_path, "--out", str(out)) == 0
    keypoints = tmp_path / "kp" / "keypoints.csv"
    keypoints.write_text(keypoints.read_text().replace("fish000", "fishA"))
    assert _lengths(tmp_path, "--out", str(out)) == 2
    assert "input keypoints changed" in capsys.readouterr().err


def test_overwrite_deletes_only_the_files_fishnb_wrote(tmp_path):
    folder = tmp_path / "kp"
    assert main(["synth", "--out", str(folder), "--keypoints-only", "--fish", "3,3"]) == 0
    (folder / "notes.txt").write_text("mine")
    assert main(["synth", "--out", str(folder), "--keypoints-only", "--fish", "4,4", "--seed", "3"]) == 2
    assert main(["synth", "--out", str(folder), "--keypoints-only", "--fish", "4,4", "--seed", "3", "--overwrite"]) == 0
    assert (folder / "notes.txt").read_text() == "mine"
    assert len(pd.read_csv(folder / "lengths_true.csv")) == 4
    assert sorted(json.loads((folder / output.MANIFEST_NAME).read_text())["files"]) == ["keypoints.csv", "lengths_true.csv", "rig.json"]


def test_a_dataset_from_before_records_is_replaced_by_its_own_file_list(tmp_path):
    folder = tmp_path / "ds"
    synthesize(folder, SynthOptions(scene="plain", pairs=1, seed=1, fish=(3, 4), image_format="jpg"), size=(306, 256), progress=False)
    (folder / output.MANIFEST_NAME).unlink()
    (folder / "images" / "left" / "mine.jpg").write_bytes(b"a photo of my own")
    options = SynthOptions(scene="plain", pairs=1, seed=2, fish=(3, 4), image_format="png")
    with pytest.raises(FishnbInputError, match="--overwrite"):
        synthesize(folder, options, size=(306, 256), progress=False)
    synthesize(folder, options, size=(306, 256), overwrite=True, progress=False)
    assert sorted(p.name for p in (folder / "images" / "left").iterdir()) == ["mine.jpg", "s00_c0000_f00.png"]


# ---------------------------------------------------------------- resume


def test_an_interrupted_measure_resumes_byte_for_byte_and_cuts_a_torn_row(datasets, tmp_path, monkeypatch):
    whole, resumed = tmp_path / "whole.csv", tmp_path / "resumed.csv"
    assert _measure(datasets / "a", whole) == 0
    calls = []
    measure_pair = OracleDetector.__call__

    def terminated_at_the_second_pair(self, pair, *args, **kwargs):
        calls.append(pair)
        if len(calls) == 2:
            signal.raise_signal(signal.SIGTERM)  # what a scheduler sends; fishnb ends as on Ctrl-C
        return measure_pair(self, pair, *args, **kwargs)

    monkeypatch.setattr(OracleDetector, "__call__", terminated_at_the_second_pair)
    assert _measure(datasets / "a", resumed) == 130
    with resumed.open("a") as handle:
        handle.write("s00_c0001_f00,2025-03-03,0,0,")  # a torn last row, as a kill mid-write leaves it
    monkeypatch.setattr(OracleDetector, "__call__", measure_pair)
    assert _measure(datasets / "a", resumed) == 0
    assert resumed.read_bytes() == whole.read_bytes()


def test_a_measure_interrupted_in_lanes_resumes_byte_for_byte(datasets, tmp_path, monkeypatch):
    """Interrupted while two pairs run at once: what was written is the rows of whole pairs in order, and the resumed table is the whole one."""
    whole, resumed = tmp_path / "whole.csv", tmp_path / "resumed.csv"
    assert _measure(datasets / "a", whole) == 0
    calls, detect = [], OracleDetector.__call__

    def terminated_at_the_third_pair(self, pair, *args, **kwargs):
        calls.append(pair)
        if len(calls) == 3:
            signal.raise_signal(signal.SIGTERM)
        return detect(self, pair, *args, **kwargs)

    monkeypatch.setattr(OracleDetector, "__call__", terminated_at_the_third_pair)
    assert _measure(datasets / "a", resumed, "--lanes", "2") == 130
    assert not resumed.exists() or whole.read_bytes().startswith(resumed.read_bytes())  # whole pairs' rows, in order, or none
    monkeypatch.setattr(OracleDetector, "__call__", detect)
    assert _measure(datasets / "a", resumed, "--lanes", "2") == 0
    assert resumed.read_bytes() == whole.read_bytes()


def test_resume_skips_finished_pairs(datasets, tmp_path, monkeypatch):
    out = tmp_path / "m.csv"
    assert _measure(datasets / "a", out) == 0
    monkeypatch.setattr(OracleDetector, "__call__", lambda *a, **k: pytest.fail("a finished pair was measured again"))
    assert _measure(datasets / "a", out) == 0


def test_the_number_of_lanes_is_not_a_setting(datasets, tmp_path, monkeypatch):
    """The rows do not depend on how many pairs run at once: a table made one pair at a time resumes in lanes."""
    out = tmp_path / "m.csv"
    assert _measure(datasets / "a", out, "--lanes", "1") == 0
    monkeypatch.setattr(OracleDetector, "__call__", lambda *a, **k: pytest.fail("a finished pair was measured again"))
    assert _measure(datasets / "a", out, "--lanes", "3") == 0


@pytest.mark.parametrize("second, message", [
    (lambda d: ["--pairs", str(d / "b")], "measured from other or changed images"),
    (lambda d: ["--pairs", str(d / "a"), "--filters", "Qu,Te,Di"], "filters \"Qu,Di\" -> \"Qu,Te,Di\""),
    (lambda d: ["--pairs", str(d / "a"), "--oracle-noise-px", "2"], "oracle_noise_px 1.0 -> 2.0"),
])
def test_a_table_of_other_pairs_or_settings_is_not_resumed(datasets, tmp_path, capsys, second, message):
    out = tmp_path / "m.csv"
    assert _measure(datasets / "a", out) == 0
    before = out.read_bytes()
    argv = ["measure", "--oracle-noise-px", "1", "--keypoint-model", "none", "--out", str(out)]
    assert main([*argv, *second(datasets)]) == 2
    err = capsys.readouterr().err
    assert message in err and "--overwrite" in err
    assert out.read_bytes() == before
    assert main([*argv, *second(datasets), "--overwrite"]) == 0


def test_a_table_of_other_networks_is_not_resumed(datasets, tmp_path, capsys, monkeypatch):
    """The networks' files are inputs of a measurement table, the shipped ones too: after the shipped keypoint model changed
    (here its operating point), the same command does not add rows to a table the old one made."""
    import json

    import onnx

    import fishnb.detect.topdown as topdown

    shipped = tmp_path / "models" / topdown.SHIPPED_KEYPOINT_MODEL.name
    shipped.parent.mkdir()
    shipped.write_bytes(topdown.SHIPPED_KEYPOINT_MODEL.read_bytes())
    monkeypatch.setattr(topdown, "SHIPPED_KEYPOINT_MODEL", shipped)
    left = sorted((datasets / "a" / "images" / "left").iterdir())[0]
    argv = ["measure", "--left", str(left), "--right", str(datasets / "a" / "images" / "right" / left.name), "--rig", str(datasets / "a" / "rig.json"),
            "--out", str(tmp_path / "kp.csv")]
    assert main(argv) == 0
    before = (tmp_path / "kp.csv").read_bytes()
    assert main(argv) == 0 and (tmp_path / "kp.csv").read_bytes() == before  # the same models: resumed, nothing to do
    model = onnx.load(str(shipped))
    entry = next(e for e in model.metadata_props if e.key == topdown.METADATA_TOPDOWN)
    entry.value = json.dumps({**json.loads(entry.value), "max_reprojection_px": 2.0})
    onnx.save(model, str(shipped))
    capsys.readouterr()
    assert main(argv) == 2
    assert "--overwrite" in capsys.readouterr().err and (tmp_path / "kp.csv").read_bytes() == before


def test_another_single_pair_into_the_same_table_is_refused(datasets, tmp_path, capsys):
    left = sorted((datasets / "a" / "images" / "left").iterdir())
    out = tmp_path / "one.csv"

    def one(i):
        pair = ["--left", str(left[i]), "--right", str(datasets / "a" / "images" / "right" / left[i].name)]
        return main(["measure", "--rig", str(datasets / "a" / "rig.json"), *pair, "--keypoint-model", "none", "--conf", "0.9", "--out", str(out)])

    assert one(0) == 0
    assert one(1) == 2
    assert "--overwrite" in capsys.readouterr().err


def test_no_resume_starts_again_on_a_fishnb_table(datasets, tmp_path, monkeypatch):
    out = tmp_path / "m.csv"
    assert _measure(datasets / "a", out) == 0
    calls = []
    measure_pair = OracleDetector.__call__
    monkeypatch.setattr(OracleDetector, "__call__", lambda self, pair, *a, **k: calls.append(pair) or measure_pair(self, pair, *a, **k))
    assert _measure(datasets / "a", out, "--no-resume") == 0
    assert len(calls) == 3


def test_a_parquet_table_leaves_no_partial_csv(datasets, tmp_path):
    out = tmp_path / "m.parquet"
    assert _measure(datasets / "a", out) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.parquet", "m.parquet.fishnb.json"]
    assert _measure(datasets / "a", out) == 0
    assert len(pd.read_parquet(out)) > 0


def test_a_second_run_on_the_same_output_refuses(datasets, tmp_path, capsys):
    out = tmp_path / "m.csv"
    with output.claim(out, output.Provenance("another run")):
        assert _measure(datasets / "a", out) == 2
    assert "another fishnb run is writing it now" in capsys.readouterr().err
    assert not out.exists() and _measure(datasets / "a", out) == 0
