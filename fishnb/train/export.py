"""Export the two-stage model to ONNX for :mod:`fishnb.detect`.

Ultralytics' exporter does the work (BN folding, export-mode heads, opset,
onnxslim); the quality head appends its softmax as the last three output
channels, ``(B, 4 + 1 + 15 + 3, anchors)`` for one class and five keypoints.
The batch axis is dynamic, so both images of a stereo pair run in one call
(and so are height and width: a model exported at 1024 also runs at other
multiples of 32).  fishnb's metadata is added beside ultralytics' own:
``fishnb_keypoints`` and ``fishnb_quality_classes`` (JSON lists), and
``fishnb_training`` (JSON: how the model was trained).
"""

import json
import warnings
from pathlib import Path

import onnx
from ultralytics import YOLO

from fishnb.detect.model import METADATA_KEYPOINTS, METADATA_QUALITY
from fishnb.keypoints import KEYPOINTS, QUALITY_CLASSES
from fishnb.train.head import attach_quality_head
from fishnb.train.stage2 import load_quality_head

METADATA_TRAINING = "fishnb_training"


def export_onnx(stage1_weights: Path, quality_weights: Path, out: Path, imgsz: int = 1024, training: dict | None = None, opset: int | None = None) -> Path:
    """Write ``out`` (.onnx) from the stage-1 checkpoint and the stage-2 quality branch; returns ``out``."""
    yolo = YOLO(stage1_weights)
    head = attach_quality_head(yolo.model)
    load_quality_head(head, quality_weights)
    with warnings.catch_warnings():
        # Ultralytics chooses torch's TorchScript-based exporter on purpose; torch flags it and its helpers as deprecated.
        warnings.simplefilter("ignore", DeprecationWarning)
        warnings.simplefilter("ignore", FutureWarning)
        exported = Path(yolo.export(format="onnx", imgsz=imgsz, dynamic=True, simplify=True, opset=opset, batch=1, device="cpu"))
    model = onnx.load(str(exported))
    metadata = {METADATA_KEYPOINTS: json.dumps(list(KEYPOINTS)), METADATA_QUALITY: json.dumps(list(QUALITY_CLASSES))}
    if training is not None:
        metadata[METADATA_TRAINING] = json.dumps(training)
    for entry in list(model.metadata_props):
        if entry.key in metadata:
            model.metadata_props.remove(entry)
    for key, value in metadata.items():
        model.metadata_props.add(key=key, value=value)
    out.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(model, str(out))
    if exported.resolve() != out.resolve():
        exported.unlink()
    return out
