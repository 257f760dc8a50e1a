"""Fish detection with an ONNX YOLO11-pose model and fishnb's quality head (onnxruntime)."""

from fishnb.detect.decode import Detections, decode_batch
from fishnb.detect.detect import detect, detect_arrays, detection_columns, read_image
from fishnb.detect.letterbox import Letterbox
from fishnb.detect.model import SHIPPED_MODEL, DetectorModel, load_detector

__all__ = [
    "SHIPPED_MODEL",
    "DetectorModel",
    "Detections",
    "Letterbox",
    "decode_batch",
    "detect",
    "detect_arrays",
    "detection_columns",
    "load_detector",
    "read_image",
]
