"""Continue training from an exported detector: an ONNX model back into ultralytics checkpoints.

fishnb ships its detector as ONNX only.  Ultralytics' exporter folds every
batch norm into the convolution before it, so the ONNX graph holds, for each
``Conv`` block ``X``, ``X.conv.weight`` and a bias ``X.conv.bias`` (the folded
``X.bn``), and the plain ``nn.Conv2d`` layers of the head as they were.  The
torch model is rebuilt from ``yolo11{scale}-pose.yaml`` (the scale is read off
the weight shapes), every weight is copied by name, and each batch norm is
set so that the rebuilt network computes exactly the exported function:
with ``m, s`` the mean and standard deviation of the convolution's output on
real images, ``running_mean = m``, ``running_var = s^2 - eps``, ``gamma = s``
and ``beta = m + bias``.  In eval mode that is ``x + bias``, and in train
mode, where batch statistics close to ``m, s`` replace the running ones, it is
nearly the same, so fine-tuning starts from the exported model's accuracy
instead of from a perturbed one.

Writes a stage-1 checkpoint (plain pose head, as ultralytics trains it) and
the quality branch's weights for stage 2.
"""

import datetime
from pathlib import Path

import numpy as np
import onnx
import torch
from onnx import numpy_helper
from ultralytics import __version__ as ultralytics_version
from ultralytics.nn.tasks import PoseModel

from fishnb.errors import FishnbInputError
from fishnb.keypoints import KEYPOINTS
from fishnb.train.head import attach_quality_head
from fishnb.train.stage2 import save_quality_head

SCALES = "nsmlx"


def onnx_weights(path: Path) -> dict[str, np.ndarray]:
    """``{module.weight, module.bias: array}`` of every convolution of an ONNX export, named after its torch module.

    Names come from the Conv nodes (``/model.23/cv2.2/cv2.2.2/Conv`` is module
    ``model.23.cv2.2.2``), not from the initialisers: onnxslim keeps one
    initialiser for tensors with equal values (e.g. the equal box biases of an
    untrained head), under one name.
    """
    model = onnx.load(str(path))
    tensors = {init.name: numpy_helper.to_array(init) for init in model.graph.initializer}
    weights = {}
    for node in model.graph.node:
        if node.op_type != "Conv" or not node.name.endswith("/Conv"):
            continue
        name = _module_name(node.name)
        for kind, tensor in zip(("weight", "bias"), node.input[1:3]):
            if tensor in tensors:
                weights[f"{name}.{kind}"] = tensors[tensor]
    return weights


def _module_name(node_name: str) -> str:
    """``/model.2/m.0/cv1/conv/Conv`` -> ``model.2.m.0.cv1.conv``; a scope that repeats its parent's name
    with more (``cv2.2`` then ``cv2.2.2``, items of a ModuleList) replaces it."""
    parts = []
    for scope in node_name.strip("/").split("/")[:-1]:
        if parts and scope.startswith(parts[-1] + "."):
            parts[-1] = scope
        else:
            parts.append(scope)
    return ".".join(parts)


def _scale_of(weights: dict, path: Path) -> str:
    """The YOLO11 scale whose first convolution has as many filters as the model's."""
    first = weights.get("model.0.conv.weight")
    if first is None:
        raise FishnbInputError(f"{path}: not an ultralytics YOLO export (no model.0.conv.weight); pass a stage-1 checkpoint (.pt) instead")
    for scale in SCALES:
        model = fish_pose_model(scale)
        if model.model[0].conv.weight.shape[0] == first.shape[0] and _matches(model, weights):
            return scale
    raise FishnbInputError(f"{path}: its weights fit no YOLO11 pose scale ({', '.join(SCALES)})")


def _matches(model, weights: dict) -> bool:
    """Whether every convolution of ``model`` has a weight of its shape."""
    for name, module in model.named_modules():
        if isinstance(module, torch.nn.Conv2d) and not name.endswith("dfl.conv"):
            found = weights.get(f"{name}.weight")
            if found is None or tuple(found.shape) != tuple(module.weight.shape):
                return False
    return True


def fish_pose_model(scale: str):
    """An untrained YOLO11 pose model of ``scale`` with one class and fishnb's five keypoints."""
    return PoseModel(f"yolo11{scale}-pose.yaml", nc=1, data_kpt_shape=(len(KEYPOINTS), 3), verbose=False)


def checkpoints_from_onnx(path: str | Path, out: Path, images: list[np.ndarray]) -> tuple[Path, Path]:
    """Write ``out/stage1.pt`` and ``out/quality_head.pt`` reproducing the ONNX detector ``path``.

    ``images``: a few letterboxed ``(3, H, W)`` float32 inputs (as
    :func:`fishnb.detect.letterbox.to_blob` makes them) on which the batch-norm
    statistics are measured.  Returns both paths.
    """
    path = Path(path)
    weights = onnx_weights(path)
    scale = _scale_of(weights, path)
    model = fish_pose_model(scale)
    head = attach_quality_head(model)
    state = model.state_dict()
    for name in state:
        if name.endswith((".bn.weight", ".bn.bias", ".bn.running_mean", ".bn.running_var", ".bn.num_batches_tracked")) or name.endswith("dfl.conv.weight"):
            continue
        source = weights.get(name)
        if source is None or tuple(source.shape) != tuple(state[name].shape):
            raise FishnbInputError(f"{path}: no weight {name} of shape {tuple(state[name].shape)} in the model")
        state[name] = torch.from_numpy(source.copy())
    model.load_state_dict(state)
    _fit_batch_norms(model, weights, torch.from_numpy(np.stack(images)))
    out.mkdir(parents=True, exist_ok=True)
    quality = out / "quality_head.pt"
    save_quality_head(head, quality, [])
    model.model[-1] = _plain_pose(head)
    stage1 = out / "stage1.pt"
    torch.save({"model": model, "ema": None, "updates": 0, "optimizer": None, "epoch": -1, "train_args": {"task": "pose", "model": f"yolo11{scale}-pose.yaml"},
                "date": datetime.datetime.now().isoformat(), "version": ultralytics_version, "fishnb_source": str(path)}, stage1)
    return stage1, quality


@torch.no_grad()
def _fit_batch_norms(model, weights: dict, blob: torch.Tensor) -> None:
    """Set every ``Conv`` block's batch norm to reproduce the folded bias, with real statistics (module docstring)."""
    from ultralytics.nn.modules import Conv

    blocks = [(name, module) for name, module in model.named_modules() if isinstance(module, Conv)]
    for _, block in blocks:  # first the identity: bn(y) = y + bias, which is the exported function
        bn = block.bn
        bn.running_mean.zero_()
        bn.running_var.fill_(1.0 - bn.eps)
        bn.weight.fill_(1.0)
    for name, block in blocks:
        block.bn.bias.copy_(torch.from_numpy(weights[f"{name}.conv.bias"].copy()))
    stats, hooks = {}, []
    for name, block in blocks:
        def record(module, inputs, output, name=name):
            y = output.double()
            stats[name] = (y.mean(dim=(0, 2, 3)), y.std(dim=(0, 2, 3)))
        hooks.append(block.conv.register_forward_hook(record))
    model.eval()
    model(blob.float())
    for hook in hooks:
        hook.remove()
    for name, block in blocks:
        mean, std = stats[name]
        std = std.clamp(min=1e-3)
        bn = block.bn
        bias = bn.bias.double().clone()
        bn.running_mean.copy_(mean)
        bn.running_var.copy_(std**2 - bn.eps)
        bn.weight.copy_(std)
        bn.bias.copy_(mean + bias)


def _plain_pose(head):
    """The ultralytics ``Pose`` head with ``head``'s weights (the quality branch left out)."""
    from ultralytics.nn.modules import Pose

    ch = [branch[0].conv.in_channels for branch in head.cv4]
    plain = Pose(head.nc, tuple(head.kpt_shape), head.reg_max, False, ch)
    plain.load_state_dict({k: v for k, v in head.state_dict().items() if not k.startswith("cv5.")})
    for attribute in ("i", "f", "type", "stride", "np"):
        if hasattr(head, attribute):
            setattr(plain, attribute, getattr(head, attribute))
    plain.type = "ultralytics.nn.modules.head.Pose"
    return plain
