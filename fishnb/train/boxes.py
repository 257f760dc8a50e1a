"""``python -m fishnb.train.boxes``: fit the boxes a keypoint model draws around its keypoints again.

    python -m fishnb.train.boxes MODEL.onnx --data TRAIN [MORE ...] --out NEW.onnx

The keypoint stage [Kp] draws each fish's box around its keypoints
(:func:`fishnb.detect.topdown.keypoint_boxes`) with reaches fitted to the
labelled fish of the training sets, which the recipe does when it exports the
model (:func:`fishnb.train.keypoint_stage.box_margins_of`).  This command fits
them again on the datasets given, without training the network, and writes a
copy of the model with the new ``box_margins`` and the datasets they came from
(``training.box_margins_data`` in its ``fishnb_topdown`` metadata), without
an operating point, which belongs to the old boxes: fit it again with
``python -m fishnb.train.operating``.
"""

import argparse
import json
from pathlib import Path

from fishnb.errors import FishnbInputError
from fishnb.train.metadata import check_paths, describe_dataset, rewrite_keypoint_metadata, run_script


def refit_box_margins(model: Path, datasets: list, out: Path) -> dict:
    """Write ``out``: the keypoint model ``model`` with box margins fitted on ``datasets``; returns them."""
    from fishnb.train.keypoint_stage import box_margins_of

    model, out = Path(model), Path(out)
    check_paths(model, out)
    margins = box_margins_of(datasets)
    if margins is None:
        raise FishnbInputError(f"{', '.join(map(str, datasets))}: fewer than 20 high-quality fish with all keypoints visible to fit the boxes on")

    def update(settings: dict) -> None:
        settings["box_margins"] = margins
        settings.setdefault("training", {})["box_margins_data"] = [describe_dataset(d) for d in datasets]
        # The operating point was fitted with the old boxes: fit it again (python -m fishnb.train.operating).
        for key in ("quality_weights", "max_reprojection_px"):
            settings.pop(key, None)
        settings["training"].pop("operating_point", None)

    rewrite_keypoint_metadata(model, out, update)
    return margins


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m fishnb.train.boxes", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("model", help="keypoint-stage ONNX model (e.g. data/models/fishnb-keypoints.onnx)")
    p.add_argument("--data", nargs="+", required=True, help="labelled datasets (fishnb dataset folders or their dataset.yaml)")
    p.add_argument("--out", required=True, help="the refitted model (.onnx; not the model read)")
    args = p.parse_args(argv)
    return run_script(p.prog, lambda: f"{args.out}: box margins {json.dumps(refit_box_margins(Path(args.model), args.data, Path(args.out)))}")


if __name__ == "__main__":
    raise SystemExit(main())
