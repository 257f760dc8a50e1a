"""Fish detection with an ONNX YOLO11-pose model and fishnb's quality head (onnxruntime)."""

from fishnb.detect.decode import Detections, decode_batch
from fishnb.detect.detect import detect, detect_arrays, detection_columns, read_image
from fishnb.detect.letterbox import Letterbox
from fishnb.detect.model import SHIPPED_MODEL, DetectorModel, load_detector
from fishnb.detect.oracle import OracleDetector
from fishnb.detect.topdown import SHIPPED_KEYPOINT_MODEL, KeypointModel, load_keypoint_model, score_threshold

__all__ = [
    "SHIPPED_KEYPOINT_MODEL",
    "SHIPPED_MODEL",
    "DetectorModel",
    "Detections",
    "KeypointModel",
    "Letterbox",
    "OracleDetector",
    "decode_batch",
    "detect",
    "detect_arrays",
    "detection_columns",
    "load_detector",
    "load_keypoint_model",
    "read_image",
    "score_threshold",
]
