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
    """``{module.weight, module.bias: array}`` of every convolution and linear layer of an ONNX export, named after its torch module.

    Convolutions are named from their nodes (``/model.23/cv2.2/cv2.2.2/Conv``
    is module ``model.23.cv2.2.2``), not from the initialisers: onnxslim keeps
    one initialiser for tensors with equal values (e.g. the equal box biases
    of an untrained head), under one name.  Linear layers (``Gemm`` nodes)
    keep their initialisers' names.
    """
    model = onnx.load(str(path))
    tensors = {init.name: numpy_helper.to_array(init) for init in model.graph.initializer}
    weights = {}
    for node in model.graph.node:
        if node.op_type == "Conv" and node.name.endswith("/Conv"):
            name = _module_name(node.name)
        elif node.op_type == "Gemm":
            name = node.input[1].rsplit(".", 1)[0]
        else:
            continue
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


def detector_checkpoints(path: str | Path, out: Path, items: list, imgsz: int) -> tuple[Path, Path]:
    """:func:`checkpoints_from_onnx` with the batch-norm statistics measured on (up to) the first four of ``items``
    (:class:`fishnb.formats.annotations.LabelledImage`), letterboxed to ``imgsz`` as at inference."""
    from fishnb.detect.letterbox import fit_batch, to_blob
    from fishnb.train.dataset import read_colour

    items = items[:4]
    boxes = fit_batch([item.size for item in items], (imgsz, imgsz), 32)
    return checkpoints_from_onnx(path, out, list(to_blob([box.apply(read_colour(item)) for box, item in zip(boxes, items)])))


def _fit_batch_norms(model, weights: dict, blob: torch.Tensor) -> None:
    """Set every ``Conv`` block's batch norm to reproduce the folded bias, with real statistics (module docstring)."""
    from ultralytics.nn.modules import Conv

    blocks = [(block.conv, block.bn, weights[f"{name}.conv.bias"]) for name, block in model.named_modules() if isinstance(block, Conv)]
    fit_folded_batch_norms(model, blocks, blob)


@torch.no_grad()
def fit_folded_batch_norms(model: torch.nn.Module, blocks: list, blob: torch.Tensor) -> None:
    """Make each ``(conv, bn, folded_bias)`` of ``model`` compute ``conv(x) + folded_bias`` in eval mode, with the batch
    norm's statistics measured on ``blob`` (so that train mode, which uses batch statistics, is close to it too)."""
    for _, bn, bias in blocks:  # first the identity plus the bias: the exported function
        bn.running_mean.zero_()
        bn.running_var.fill_(1.0 - bn.eps)
        bn.weight.fill_(1.0)
        bn.bias.copy_(torch.from_numpy(np.array(bias, copy=True)))
    stats, hooks = {}, []
    for k, (conv, _, _) in enumerate(blocks):
        def record(module, inputs, output, k=k):
            y = output.double()
            stats[k] = (y.mean(dim=(0, 2, 3)), y.std(dim=(0, 2, 3)))
        hooks.append(conv.register_forward_hook(record))
    model.eval()
    model(blob.float())
    for hook in hooks:
        hook.remove()
    for k, (_, bn, _) in enumerate(blocks):
        mean, std = stats[k]
        std = std.clamp(min=1e-3)
        bias = bn.bias.double().clone()
        bn.running_mean.copy_(mean)
        bn.running_var.copy_(std**2 - bn.eps)
        bn.weight.copy_(std)
        bn.bias.copy_(mean + bias)


def keypoint_checkpoint_from_onnx(path: str | Path, out: Path, crops: np.ndarray) -> Path:
    """Write ``out`` (a checkpoint :func:`fishnb.train.keypoint_stage.train_keypoint_net` starts from) that reproduces the
    exported keypoint stage ``path``; ``crops`` ``(n, H, W, 3)`` uint8 are real fish crops for the batch-norm statistics.

    The export folded each batch norm into the convolution before it (a
    weight and a bias per ``Conv`` node) and kept the linear layers; the
    network is rebuilt at the width of its first convolution and each
    folded bias goes into its batch norm as for the detector.
    """
    from fishnb.detect.topdown import crops_blob
    from fishnb.train.keypoint_net import KeypointNet

    path = Path(path)
    weights = {name.removeprefix("net."): value for name, value in onnx_weights(path).items()}  # the export wraps the network as .net
    first = weights.get("stem.0.0.weight")
    if first is None:
        raise FishnbInputError(f"{path}: not a fishnb keypoint-stage export (no stem convolution); train one with fishnb train --init scratch")
    net = KeypointNet(int(first.shape[0]))
    state, blocks = net.state_dict(), []
    modules = dict(net.named_modules())
    for name, module in modules.items():
        if isinstance(module, (torch.nn.Conv2d, torch.nn.Linear)):
            for kind in ("weight", "bias"):
                if getattr(module, kind) is None:
                    continue
                source = weights.get(f"{name}.{kind}")
                if source is None or source.shape != tuple(state[f"{name}.{kind}"].shape):
                    raise FishnbInputError(f"{path}: no {name}.{kind} of shape {tuple(state[f'{name}.{kind}'].shape)} in the export")
                state[f"{name}.{kind}"] = torch.from_numpy(source.copy())
    net.load_state_dict(state)
    for name, module in modules.items():
        if isinstance(module, torch.nn.Conv2d) and module.bias is None:
            parent, _, index = name.rpartition(".")
            bn = modules[f"{parent}.{int(index) + 1}"]
            blocks.append((module, bn, weights[f"{name}.bias"]))
    fit_folded_batch_norms(net, blocks, torch.from_numpy(crops_blob(crops)))
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"model": net.state_dict(), "width": int(first.shape[0]), "fishnb_source": str(path)}, out)
    return out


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
