"""The fishnb command's parser: flags made from the options dataclasses, and a quick ``fishnb --help``."""

from dataclasses import replace
import subprocess
import sys

import pytest

from fishnb.calibration.refractive import Options
from fishnb.cli import build_parser, calibrate, growth, main, synth, train
from fishnb.cli.app import COMMANDS
from fishnb.cli.detector import PIPELINE
from fishnb.cli.fields import field_values
from fishnb.growth import GrowthOptions, MeasurementFilters, SessionOptions, TrackOptions
from fishnb.stereo.config import PipelineConfig
from fishnb.synth.dataset import SynthOptions
from fishnb.train.finetune import TrainSettings

# A command line with no option of the flags, the dataclass and the flags it declares.
FLAG_SETS = [
    pytest.param(["growth", "t.csv", "--out", "g"], MeasurementFilters, [growth.FILTERS], id="growth-filters"),
    pytest.param(["growth", "t.csv", "--out", "g"], TrackOptions, [growth.TRACKS], id="growth-tracks"),
    pytest.param(["growth", "t.csv", "--out", "g"], SessionOptions, [growth.SESSIONS, growth.SESSION_SEED], id="growth-sessions"),
    pytest.param(["growth", "t.csv", "--out", "g"], GrowthOptions, [growth.FIT], id="growth-fit"),
    pytest.param(["synth", "--out", "s"], SynthOptions, [synth.SCENE, synth.FILES], id="synth"),
    pytest.param(["train", "a.json", "--out", "t"], TrainSettings, [train.HELD_OUT, train.SETTINGS], id="train"),
    pytest.param(["calibrate", "D", "--board", "9x6", "--square-mm", "20", "--glass-thickness-mm", "5", "--out", "r.json"], Options,
                 [calibrate.OPTIONS], id="calibrate"),
    pytest.param(["measure", "--pairs", "P", "--out", "m.csv"], PipelineConfig, [PIPELINE], id="measure"),
    pytest.param(["ablate", "A", "--out", "o"], PipelineConfig, [PIPELINE], id="ablate"),
]


@pytest.mark.parametrize("argv, options_type, flags", FLAG_SETS)
def test_a_command_line_without_the_flags_gives_the_dataclass_defaults(argv, options_type, flags):
    args = build_parser(argv[:1]).parse_args(argv)
    assert options_type(**field_values(args, options_type, *flags)) == options_type()


def test_flags_read_back_as_fields_switches_and_offs():
    args = build_parser(["growth"]).parse_args(["growth", "t.csv", "--out", "g", "--min-quality", "off", "--min-aspect", "0", "--min-angle", "30",
                                                "--no-link", "--max-gap", "4", "--bootstrap", "50", "--absolute-sigma", "--seed", "3"])
    assert MeasurementFilters(**field_values(args, MeasurementFilters, growth.FILTERS)) == MeasurementFilters(None, None, 30.0, None)
    assert TrackOptions(**field_values(args, TrackOptions, growth.TRACKS)) == TrackOptions(link=False, max_gap_frames=4)
    assert SessionOptions(**field_values(args, SessionOptions, growth.SESSIONS, growth.SESSION_SEED)) == SessionOptions(n_boot=50, seed=3)
    assert field_values(args, GrowthOptions, growth.FIT)["absolute_sigma"] is True
    args = build_parser(["synth"]).parse_args(["synth", "--out", "s", "--fish", "3,9", "--image-format", "jpg"])
    assert SynthOptions(**field_values(args, SynthOptions, synth.SCENE, synth.FILES)) == SynthOptions(fish=(3, 9), image_format="jpg")


def test_the_reprojection_limit_is_the_keypoint_stages_unless_given_or_off():
    from fishnb.cli.detector import pipeline_config
    from fishnb.detect.topdown import load_keypoint_model

    model = load_keypoint_model()

    def limit(*flags, keypoint_stage=True):
        args = build_parser(["measure"]).parse_args(["measure", "--pairs", "P", "--out", "m.csv", *flags])
        config = pipeline_config(args, args.filters).with_keypoint_model(model)  # as measure_pairs and detect_dataset take the detector's
        return replace(config, keypoint_stage=config.keypoint_stage and keypoint_stage).filters.max_reprojection_px

    assert limit() == model.max_reprojection_px is not None
    assert limit("--max-reprojection-px", "9") == 9.0 == limit("--max-reprojection-px", "9", keypoint_stage=False)
    assert limit("--max-reprojection-px", "off") is None
    assert limit("--keypoint-model", "none") is None and limit("--oracle-noise-px", "1") is None  # the limit belongs to the keypoint stage's keypoints
    assert limit(keypoint_stage=False) is None  # fishnb ablate's rows without [Kp]


@pytest.mark.parametrize("command", COMMANDS)
def test_every_command_describes_its_options(command, capsys):
    assert main([command, "--help"]) == 0
    text = capsys.readouterr().out
    assert text.startswith(f"usage: fishnb {command}") and "--timings-json FILE" in text and "--overwrite" in text


def test_fishnb_help_imports_no_stage():
    code = ("import sys, contextlib, io\nfrom fishnb.cli import main\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n    assert main(['--help']) == 0\n"
            "print(sorted(m for m in ('pandas', 'cv2', 'scipy', 'fishnb.stereo', 'fishnb.growth', 'fishnb.synth', 'fishnb.train') if m in sys.modules))")
    imported = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert imported == "[]"
