"""Known-truth cases for the detector: hand-built ONNX models whose output is a given table of anchors.

A "model" here ignores its image (output = constant + 0 x mean(image)), so
a test can place fish at known original-image pixels, map them into the
network input with the letterbox, and check that fishnb.detect brings them
back.  Building the graph needs the ``onnx`` package (the training extra).
"""

import json

import numpy as np

from fishnb.detect.letterbox import Letterbox
from fishnb.keypoints import KEYPOINTS, QUALITY_CLASSES


def fish_truth(rng, n: int, image_size=(2448, 2048)) -> dict:
    """``n`` fish: boxes (x1, y1, x2, y2), keypoints (n, 5, 2) inside them, scores, quality probabilities."""
    width, height = image_size
    centre = rng.uniform([200, 200], [width - 200, height - 200], (n, 2))
    half = rng.uniform([40, 15], [150, 60], (n, 2))
    boxes = np.concatenate([centre - half, centre + half], axis=1)
    along = np.linspace(-0.9, 0.9, len(KEYPOINTS))
    keypoints = centre[:, None] + along[None, :, None] * half[:, None] * np.array([1.0, 0.3])
    quality = rng.dirichlet(np.ones(len(QUALITY_CLASSES)), n)
    return {"boxes": boxes, "keypoints": keypoints, "scores": rng.uniform(0.5, 0.99, n), "quality": quality,
            "keypoint_conf": rng.uniform(0.2, 0.99, (n, len(KEYPOINTS)))}


def anchor_rows(truth: dict, letterbox: Letterbox, with_quality: bool = True) -> np.ndarray:
    """``(n, C)`` output rows (centre-xywh, score, keypoints x y conf, quality) in network-input coordinates."""
    corners = letterbox.to_input(truth["boxes"].reshape(-1, 2, 2))
    xywh = np.concatenate([corners.mean(axis=1), corners[:, 1] - corners[:, 0]], axis=1)
    keypoints = np.concatenate([letterbox.to_input(truth["keypoints"]), truth["keypoint_conf"][..., None]], axis=2)
    parts = [xywh, truth["scores"][:, None], keypoints.reshape(len(xywh), -1)]
    if with_quality:
        parts.append(truth["quality"])
    return np.concatenate(parts, axis=1)


def constant_model(path, rows: np.ndarray, input_size: int = 1024, metadata: dict | None = None, batch="batch") -> None:
    """Write an ONNX model whose output ``(B, C, A)`` is ``rows.T`` for every image of the batch."""
    import onnx
    from onnx import TensorProto, helper

    constant = rows.T[None].astype(np.float32)
    nodes = [
        helper.make_node("Flatten", ["images"], ["flat"], axis=1),
        helper.make_node("ReduceMean", ["flat", "axes"], ["mean"], keepdims=1),
        helper.make_node("Unsqueeze", ["mean", "axes2"], ["mean3"]),
        helper.make_node("Mul", ["mean3", "zero"], ["nothing"]),
        helper.make_node("Add", ["nothing", "table"], ["output0"]),
    ]
    initializers = [
        helper.make_tensor("axes", TensorProto.INT64, [1], [1]),
        helper.make_tensor("axes2", TensorProto.INT64, [1], [2]),
        helper.make_tensor("zero", TensorProto.FLOAT, [], [0.0]),
        onnx.numpy_helper.from_array(constant, "table"),
    ]
    graph = helper.make_graph(
        nodes,
        "constant-detector",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, [batch, 3, input_size, input_size])],
        [helper.make_tensor_value_info("output0", TensorProto.FLOAT, [batch, constant.shape[1], constant.shape[2]])],
        initializers,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])
    model.ir_version = 10
    defaults = {
        "names": "{0: 'fish'}",
        "imgsz": f"[{input_size}, {input_size}]",
        "kpt_shape": "[5, 3]",
        "fishnb_keypoints": json.dumps(list(KEYPOINTS)),
        "fishnb_quality_classes": json.dumps(list(QUALITY_CLASSES)),
    }
    for key, value in {**defaults, **(metadata or {})}.items():
        if value is not None:
            model.metadata_props.add(key=key, value=value)
    onnx.save(model, str(path))
