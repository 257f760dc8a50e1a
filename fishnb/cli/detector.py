"""The detector options that ``detect``, ``measure``, ``ablate`` and ``demo`` share, and the detector and pipeline they make."""

from pathlib import Path

from fishnb.cli.common import PIXELS, PROBABILITY, SEED
from fishnb.cli.fields import Flag, add_fields, field_values
from fishnb.errors import FishnbInputError
from fishnb.validate import number

MODEL_HELP = ("ONNX detector, or a model folder from fishnb train (with its keypoint stage); "
              "default: the shipped data/models/fishnb-yolo11n-pose-quality.onnx")
# The PipelineConfig fields that measure and ablate set.
OFF = "off"


def _limit_or_off(text: str):
    """A positive number of pixels, or ``off``."""
    import argparse

    if text.strip().lower() == OFF:
        return OFF
    try:
        return number(0, 10_000, low_open=True)(text)
    except argparse.ArgumentTypeError as err:
        raise argparse.ArgumentTypeError(f"{err}, or {OFF}") from None


PIPELINE = {
    "max_reprojection_px": Flag("also drop matches whose keypoints miss each other by more than PX (RMS reprojection); 'off': never "
                                "(default: the limit the keypoint model carries, where it runs; off without it, as the paper)",
                                _limit_or_off, metavar="PX|off", off=OFF),
}


def add_keypoint_model_option(p) -> None:
    p.add_argument("--keypoint-model", type=_keypoint_model, default=None, metavar="ONNX|none",
                   help="the keypoint stage [Kp] that finds each fish's keypoints again at full resolution (default: the shipped "
                        "data/models/fishnb-keypoints.onnx; 'none': the detector's own keypoints)")


def _keypoint_model(text: str):
    """``--keypoint-model`` as :class:`fishnb.stereo.run.OnnxDetector` takes it: a path, or ``False`` for none."""
    return False if text.lower() == "none" else Path(text)


def add_detector_options(p) -> None:
    """The network or the oracle, its keypoint stage and score threshold, and the reprojection filter."""
    from fishnb.detect.decode import CONF
    from fishnb.detect.oracle import NOISE_SEED
    from fishnb.detect.topdown import MIN_SCORE
    from fishnb.stereo.config import PipelineConfig

    source = p.add_mutually_exclusive_group()
    source.add_argument("--model", type=Path, default=None, help=MODEL_HELP)
    source.add_argument("--oracle-noise-px", type=PIXELS, metavar="SIGMA", default=None,
                        help="instead of the network, ground-truth keypoints (truth.csv) with Gaussian noise of SIGMA px")
    add_keypoint_model_option(p)
    p.add_argument("--conf", type=PROBABILITY, default=None,
                   help=f"minimum detection score, in (0, 1] (default {CONF:g}; {MIN_SCORE:g} with the keypoint stage, which judges each detection again)")
    p.add_argument("--seed", type=SEED, default=NOISE_SEED, help="seed of the oracle's noise (default %(default)s)")
    p.add_argument("--lanes", type=number(1, 64, integer=True), default=None, metavar="N",
                   help="pairs worked on at once, each on a thread of its own, the networks' CPU threads shared out among them "
                        "(default: one per core, up to 4; 2 on a GPU; 1: one pair at a time, networks on all cores); the rows are the same")
    add_fields(p, PipelineConfig, PIPELINE)


def pipeline_config(args, components: str | None = None):
    """The :class:`fishnb.stereo.config.PipelineConfig` of the options, with the filters ``components`` (as given) when named."""
    from dataclasses import replace

    from fishnb.stereo.config import PipelineConfig

    config = PipelineConfig() if components is None else PipelineConfig().with_components(components)
    # The oracle's keypoints are the truth: it has no keypoint stage.
    keypoint_stage = args.keypoint_model is not False and args.oracle_noise_px is None
    return replace(config, **field_values(args, PipelineConfig, PIPELINE), keypoint_stage=keypoint_stage, keypoint_limit=args.max_reprojection_px != OFF)


def detector(args, folder: Path | None):
    """The network of ``--model``, or with ``--oracle-noise-px`` the noisy truth of the dataset ``folder``."""
    from fishnb.stereo.run import OnnxDetector

    if args.oracle_noise_px is None:
        return OnnxDetector(args.model, conf=args.conf, keypoint_model=args.keypoint_model, lanes=args.lanes)
    from fishnb.detect.oracle import OracleDetector
    from fishnb.evaluate import read_truth

    if folder is None:
        raise FishnbInputError("--oracle-noise-px needs a dataset folder with truth.csv (--pairs DIR)")
    return OracleDetector(read_truth(folder / "truth.csv"), args.oracle_noise_px, args.seed, str(folder / "truth.csv"))


def use_model_folder(args) -> None:
    """``--model DIR`` (a model folder, ``fishnb train``'s ``OUT/model``) brings its keypoint stage, unless ``--keypoint-model`` names one."""
    if getattr(args, "model", None) is not None and args.model.is_dir() and getattr(args, "keypoint_model", False) is None:
        args.keypoint_model = args.model
