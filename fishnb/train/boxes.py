"""``python -m fishnb.train.boxes``: fit the boxes a keypoint model draws around its keypoints again.

    python -m fishnb.train.boxes MODEL.onnx --data TRAIN [MORE ...] --out NEW.onnx

The keypoint stage [Kp] draws each fish's box around its keypoints
(:func:`fishnb.detect.topdown.keypoint_boxes`) with reaches fitted to the
labelled fish of the training sets, which the recipe does when it exports the
model (:func:`fishnb.train.keypoint_stage.box_margins_of`).  This command fits
them again on the datasets given, without training the network, and writes a
copy of the model with the new ``box_margins`` and the datasets they came from
(``training.box_margins_data`` in its ``fishnb_topdown`` metadata).
"""

import argparse
import json
import sys
from pathlib import Path

from fishnb.detect.topdown import METADATA_TOPDOWN, load_keypoint_model
from fishnb.errors import FishnbInputError
from fishnb.output import atomic_path


def _describe(dataset) -> str:
    """A dataset as the model's record names it: the folder and, for a synthetic one, the ``fishnb synth`` options."""
    folder = Path(dataset)
    folder = folder.parent if folder.suffix in (".yaml", ".yml") else folder
    meta = folder / "meta.json"
    if not meta.is_file():
        return folder.name
    options = json.loads(meta.read_text()).get("options", {})
    return f"{folder.name} (fishnb synth --scene {options.get('scene')} --seed {options.get('seed')} --pairs {options.get('pairs')})"


def refit_box_margins(model: Path, datasets: list, out: Path) -> dict:
    """Write ``out``: the keypoint model ``model`` with box margins fitted on ``datasets``; returns them."""
    import onnx

    from fishnb.train.keypoint_stage import box_margins_of

    model, out = Path(model), Path(out)
    if not model.is_file():
        raise FishnbInputError(f"{model}: no such keypoint model file")
    if out.resolve() == model.resolve():
        raise FishnbInputError(f"{out}: is the model read; write the refitted model to another file")
    try:
        proto = onnx.load(str(model))
    except Exception as err:  # onnx raises its own decode errors
        raise FishnbInputError(f"{model}: not an ONNX model ({err})") from None
    entry = next((e for e in proto.metadata_props if e.key == METADATA_TOPDOWN), None)
    if entry is None:
        raise FishnbInputError(f"{model}: has no '{METADATA_TOPDOWN}' metadata: not a keypoint-stage model")
    margins = box_margins_of(datasets)
    if margins is None:
        raise FishnbInputError(f"{', '.join(map(str, datasets))}: fewer than 20 high-quality fish with all keypoints visible to fit the boxes on")
    settings = json.loads(entry.value)
    settings["box_margins"] = margins
    settings.setdefault("training", {})["box_margins_data"] = [_describe(d) for d in datasets]
    entry.value = json.dumps(settings)
    with atomic_path(out) as temp:
        onnx.save(proto, str(temp))
    load_keypoint_model(out)  # what fishnb will read
    return margins


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m fishnb.train.boxes", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("model", help="keypoint-stage ONNX model (e.g. data/models/fishnb-keypoints.onnx)")
    p.add_argument("--data", nargs="+", required=True, help="labelled datasets (fishnb dataset folders or their dataset.yaml)")
    p.add_argument("--out", required=True, help="the refitted model (.onnx; not the model read)")
    args = p.parse_args(argv)
    try:
        margins = refit_box_margins(Path(args.model), args.data, Path(args.out))
    except FishnbInputError as err:
        print(f"python -m fishnb.train.boxes: error: {err}", file=sys.stderr)
        return 2
    print(f"{args.out}: box margins {json.dumps(margins)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
