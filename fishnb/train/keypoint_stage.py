"""Training the keypoint stage [Kp]: the loop, its per-epoch checkpoints, the held-out curve and the ONNX export.

Loss per keypoint labelled inside the image, in crop pixels: the Laplace
negative log-likelihood ``|d_x| / b_x + |d_y| / b_y + log b_x + log b_y``
of the soft-argmax position (the scales ``b`` learn the error to expect),
plus the cross entropy of the heatmap against a Gaussian of one heatmap cell
around the label (it shapes the heatmaps early, when the scales are still
large), plus the binary cross entropy of visibility (labelled visible vs
hidden); and per fish the cross entropy of its quality class, each class
weighted by ``n / (3 n_class)`` so that the rarer ``low`` and ``high`` fish
count as much as the many ``medium`` ones.  AdamW, one-cycle cosine schedule.

Every epoch ends with a checkpoint (``RUN/keypoints/last.pt``: weights,
optimiser, scheduler, random state, history) and a validation on held-out
patches cut as the detector's boxes would be (fixed jitter); a stopped run
continues from ``last.pt`` with the same command.  ``best.pt`` keeps the
epoch with the lowest held-out median error of ``high`` fish.
"""

import json
import time
import warnings
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F

from fishnb.detect.topdown import CROP_SIZE, MARGIN, METADATA_TOPDOWN, crops_blob, fit_box_margins
from fishnb.keypoints import KEYPOINTS, QUALITY_CLASSES
from fishnb.train.dataset import read_dataset
from fishnb.train.keypoint_data import MOUTH, CAUDAL, CropSampler, Jitter, photometric
from fishnb.train.keypoint_net import ExportWrapper, KeypointNet

HIGH = QUALITY_CLASSES.index("high")
OUTPUTS = ("keypoints", "log_scale", "visible", "quality")


def batch_of(sampler: CropSampler, indices, rng: np.random.Generator | None):
    crops, targets, states = zip(*(sampler.sample(int(i), rng) for i in indices))
    crops = np.stack([photometric(c, rng) for c in crops]) if rng is not None else np.stack(crops)
    quality = torch.from_numpy(sampler.index["quality"][np.asarray(indices, int)]).long()
    return torch.from_numpy(crops_blob(crops)), torch.from_numpy(np.stack(targets)).float(), torch.from_numpy(np.stack(states)).long(), quality


def quality_weights(sampler: CropSampler) -> torch.Tensor:
    """``n / (3 n_class)`` over the labelled fish (1 for a class that never occurs)."""
    labels = sampler.index["quality"]
    counts = np.bincount(labels[labels >= 0], minlength=len(QUALITY_CLASSES)).astype(float)
    return torch.tensor(np.where(counts > 0, counts.sum() / (len(QUALITY_CLASSES) * np.maximum(counts, 1)), 1.0), dtype=torch.float32)


def keypoint_loss(outputs, target: torch.Tensor, state: torch.Tensor, quality: torch.Tensor, weights: torch.Tensor, stride: int = 4) -> tuple[torch.Tensor, dict]:
    """The loss of the module docstring, averaged over labelled keypoints (and fish); also its parts."""
    keypoints, log_scale, visible_logit, quality_logit, heatmaps = outputs
    labelled = (state > 0) & torch.isfinite(target).all(-1)
    safe = torch.where(labelled[..., None], target, torch.zeros_like(target))
    log_scale = log_scale.clamp(-4.0, 6.0)
    nll = ((keypoints - safe).abs() / log_scale.exp() + log_scale).sum(-1)
    b, k, h, w = heatmaps.shape
    xs = torch.arange(w, dtype=target.dtype, device=target.device) * stride + (stride - 1) / 2
    ys = torch.arange(h, dtype=target.dtype, device=target.device) * stride + (stride - 1) / 2
    gauss = torch.exp(-((ys[None, None, :, None] - safe[..., 1, None, None]) ** 2 + (xs[None, None, None, :] - safe[..., 0, None, None]) ** 2) / (2 * stride**2))
    gauss = gauss / gauss.flatten(2).sum(-1).clamp(min=1e-12)[..., None, None]
    heat = -(gauss.flatten(2) * heatmaps.flatten(2).log_softmax(-1)).sum(-1)
    vis = F.binary_cross_entropy_with_logits(visible_logit, (state == 2).float(), reduction="none")
    n = labelled.sum().clamp(min=1)
    parts = {"nll": (nll * labelled).sum() / n, "heatmap": (heat * labelled).sum() / n, "visible": (vis * labelled).sum() / n}
    parts["quality"] = F.cross_entropy(quality_logit, quality, weight=weights, ignore_index=-1) if (quality >= 0).any() else quality_logit.sum() * 0
    total = parts["nll"] + parts["heatmap"] + 0.2 * parts["visible"] + 0.5 * parts["quality"]
    return total, {key: float(value.detach()) for key, value in parts.items()}


@torch.no_grad()
def validate(net: KeypointNet, sampler: CropSampler, seed: int = 1, batch: int = 128, device: str = "cpu") -> dict:
    """Held-out errors in image pixels, with boxes and axes jittered as a detector's (fixed seed), no photometric noise."""
    net.eval()
    rng = np.random.default_rng(seed)
    errors, high, head_tail, sds, predicted = [], [], [], [], []
    quality = sampler.index["quality"]
    for start in range(0, len(sampler), batch):
        indices = range(start, min(start + batch, len(sampler)))
        samples = [sampler.sample(i, rng) for i in indices]
        crops = torch.from_numpy(crops_blob(np.stack([s[0] for s in samples]))).to(device)
        keypoints, log_scale, _, quality_logit, _ = (t.cpu() for t in net(crops))
        predicted.append(quality_logit.argmax(1).numpy())
        for j, i in enumerate(indices):
            _, target, state = samples[j]
            scale = _crop_scale(sampler, i)
            error = np.linalg.norm(keypoints[j].numpy() - target, axis=-1) * scale
            error[state == 0] = np.nan
            errors.append(error)
            high.append(quality[i] == HIGH)
            sds.append(scale * np.sqrt(np.exp(2 * log_scale[j].clamp(-4, 6).numpy()).sum(-1)))
            mouth = keypoints[j, MOUTH].numpy()
            right = np.linalg.norm(mouth - target[MOUTH]) < np.linalg.norm(mouth - target[CAUDAL]) if np.isfinite(target[[MOUTH, CAUDAL]]).all() else np.nan
            head_tail.append(right)
    errors, high, head_tail, sds = np.array(errors), np.array(high), np.array(head_tail, float), np.array(sds)
    predicted, low = np.concatenate(predicted), QUALITY_CLASSES.index("low")
    z = errors / np.maximum(sds, 1e-6)
    result = {
        "fish": len(errors),
        "fish_high": int(high.sum()),
        "median_error_px_high": float(np.nanmedian(errors[high])) if high.any() else None,
        "median_error_px_all": float(np.nanmedian(errors)),
        "head_tail_right_high": float(np.nanmean(head_tail[high])) if high.any() else None,
        "head_tail_right_all": float(np.nanmean(head_tail)),
        # |error| / sd of a 2D isotropic Gaussian has RMS sqrt(2): report the ratio to it
        "error_over_sd_rms": float(np.sqrt(np.nanmean(z**2)) / np.sqrt(2)),
        "quality_accuracy": float(np.mean(predicted[quality >= 0] == quality[quality >= 0])),
        "quality_low_predicted_low": float(np.mean(predicted[quality == low] == low)) if (quality == low).any() else None,
        "quality_predicted_high_is_low": float(np.mean(quality[predicted == HIGH] == low)) if (predicted == HIGH).any() else None,
    }
    for k, name in enumerate(KEYPOINTS):
        result[f"median_error_px_high_{name}"] = float(np.nanmedian(errors[high, k])) if high.any() else None
    return result


def _crop_scale(sampler: CropSampler, i: int) -> float:
    """Image pixels per crop pixel of the labelled crop of fish ``i`` (errors are reported in image pixels)."""
    from fishnb.detect.topdown import crop_transforms
    from fishnb.train.keypoint_data import true_axis_angles

    box, keypoints = sampler.index["box"][i][None], sampler.index["keypoints"][i][None]
    transform = crop_transforms(box, true_axis_angles(box, keypoints), sampler.crop_size, sampler.margin)[0]
    return float(np.hypot(transform[0, 0], transform[1, 0]))


def train_keypoint_net(train: Path, val: Path, run: Path, epochs: int = 30, batch: int = 64, lr: float = 3e-3, width: int = 16,
                       seed: int = 0, minutes: float | None = None, init: Path | None = None, device: str = "cpu", log=print) -> dict:
    """Train (or continue, from ``run/last.pt``) on ``device`` (``cpu``, ``0`` or ``cuda:0``) and return the history; see the module docstring."""
    device = f"cuda:{device}" if str(device).isdigit() else str(device)
    torch.manual_seed(seed)
    run.mkdir(parents=True, exist_ok=True)
    sampler, held_out = CropSampler(train), CropSampler(val, jitter=Jitter(box_sd=0.04, angle_sd_deg=4.0, angle_outlier_share=0.05))
    net = KeypointNet(width).to(device)
    steps_per_epoch = max(len(sampler) // batch, 1)
    weights = quality_weights(sampler).to(device)
    optimizer = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=1e-4)
    scheduler = torch.optim.lr_scheduler.OneCycleLR(optimizer, max_lr=lr, total_steps=epochs * steps_per_epoch, pct_start=0.1)
    state = {"epoch": 0, "history": [], "best": None}
    last = run / "last.pt"
    if last.is_file():
        checkpoint = torch.load(last, map_location="cpu", weights_only=False)
        net.load_state_dict(checkpoint["model"])
        optimizer.load_state_dict(checkpoint["optimizer"])
        scheduler.load_state_dict(checkpoint["scheduler"])
        state = checkpoint["state"]
        log(f"keypoints: continuing {last} after epoch {state['epoch']}")
    elif init is not None:
        net.load_state_dict(torch.load(init, map_location="cpu", weights_only=False)["model"])
    rng = np.random.default_rng([seed, state["epoch"]])
    deadline = time.monotonic() + 60 * minutes if minutes else None
    while state["epoch"] < epochs:
        net.train()
        start, totals = time.perf_counter(), {}
        order = rng.permutation(len(sampler))
        for step in range(steps_per_epoch):
            crops, target, states, quality = (t.to(device) for t in batch_of(sampler, order[step * batch : (step + 1) * batch], rng))
            loss, parts = keypoint_loss(net(crops), target, states, quality, weights)
            optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 5.0)
            optimizer.step()
            scheduler.step()
            for key, value in parts.items():
                totals[key] = totals.get(key, 0.0) + value / steps_per_epoch
            if (step + 1) % 50 == 0:
                log(f"keypoints: epoch {state['epoch'] + 1} step {step + 1}/{steps_per_epoch} loss {loss.item():.3f} ({time.perf_counter() - start:.0f} s)")
            if deadline and time.monotonic() > deadline:
                break
        state["epoch"] += 1
        record = {"epoch": state["epoch"], **totals, "train_seconds": round(time.perf_counter() - start, 1), **validate(net, held_out, device=device)}
        state["history"].append(record)
        log("keypoints: " + json.dumps({k: (round(v, 3) if isinstance(v, float) else v) for k, v in record.items()}))
        checkpoint = {"model": net.state_dict(), "optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(), "state": state, "width": width}
        if state["best"] is None or record["median_error_px_high"] < state["best"]["median_error_px_high"]:
            state["best"] = record
            torch.save(checkpoint, run / "best.pt")
        torch.save(checkpoint, run / "last.tmp")
        (run / "last.tmp").replace(last)
        (run / "history.json").write_text(json.dumps(state["history"], indent=1) + "\n")
        if deadline and time.monotonic() > deadline:
            log("keypoints: time budget reached")
            break
    return state


def box_margins_of(datasets: list[Path], minimum: int = 20) -> dict | None:
    """:func:`fishnb.detect.topdown.fit_box_margins` on the ``high`` fish of labelled datasets whose five keypoints are all
    visible; None with fewer than ``minimum`` such fish (the model then keeps the detector's boxes)."""
    high = QUALITY_CLASSES.index("high")
    fish = [(item.keypoints_px[i], item.boxes_px[i]) for folder in datasets for item in read_dataset(folder)
            for i in range(len(item)) if item.quality[i] == high and (item.visibility[i] == 2).all()]
    if len(fish) < minimum:
        return None
    return fit_box_margins(np.stack([k for k, _ in fish]), np.stack([b for _, b in fish]))


def export_keypoint_onnx(checkpoint: Path, out: Path, training: dict | None = None, box_margins: dict | None = None, sd_scale: float = 1.0) -> Path:
    """The ONNX model of a checkpoint, with the crop geometry, the boxes' margins around the keypoints and the
    factor that makes its standard deviations match held-out errors (``sd_scale``) in its metadata."""
    import onnx

    saved = torch.load(checkpoint, map_location="cpu", weights_only=False)
    net = KeypointNet(saved.get("width", 16))
    net.load_state_dict(saved["model"])
    net.eval()
    width, height = CROP_SIZE
    out.parent.mkdir(parents=True, exist_ok=True)
    with warnings.catch_warnings():
        # The TorchScript-based exporter (what ultralytics uses too) needs no onnxscript; torch flags it as deprecated.
        warnings.simplefilter("ignore", DeprecationWarning)
        warnings.simplefilter("ignore", FutureWarning)
        torch.onnx.export(ExportWrapper(net), torch.zeros(1, 3, height, width), str(out), input_names=["crops"],
                          output_names=list(OUTPUTS), opset_version=18, dynamo=False,
                          dynamic_axes={"crops": {0: "batch"}, **{name: {0: "batch"} for name in OUTPUTS}})
    model = onnx.load(str(out))
    settings = {"keypoints": list(KEYPOINTS), "crop_size": [width, height], "margin": MARGIN, "training": training or {}}
    if box_margins is not None:
        settings["box_margins"] = box_margins
    settings["sd_scale"] = float(sd_scale) if np.isfinite(sd_scale) and sd_scale > 0 else 1.0  # no held-out errors: the network's own
    model.metadata_props.add(key=METADATA_TOPDOWN, value=json.dumps(settings))
    onnx.save(model, str(out))
    return out
