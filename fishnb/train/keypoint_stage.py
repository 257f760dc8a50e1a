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
import math
import time
import warnings
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F

from fishnb.detect.topdown import CROP_SIZE, MARGIN, METADATA_TOPDOWN, crops_blob, fit_box_margins
from fishnb.errors import FishnbInputError
from fishnb.keypoints import CAUDAL, KEYPOINTS, MOUTH, QUALITY_CLASSES
from fishnb.train.dataset import labelled_images
from fishnb.train.keypoint_data import CropSampler, Jitter, photometric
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
        "median_error_px_high": _finite(np.nanmedian, errors[high]),
        "median_error_px_all": _finite(np.nanmedian, errors),
        "head_tail_right_high": _finite(np.nanmean, head_tail[high]),
        "head_tail_right_all": _finite(np.nanmean, head_tail),
        # |error| / sd of a 2D isotropic Gaussian has RMS sqrt(2): report the ratio to it
        "error_over_sd_rms": float(np.sqrt(np.nanmean(z**2)) / np.sqrt(2)),
        "quality_accuracy": float(np.mean(predicted[quality >= 0] == quality[quality >= 0])) if (quality >= 0).any() else None,
        "quality_low_predicted_low": float(np.mean(predicted[quality == low] == low)) if (quality == low).any() else None,
        "quality_predicted_high_is_low": float(np.mean(quality[predicted == HIGH] == low)) if (predicted == HIGH).any() else None,
    }
    for k, name in enumerate(KEYPOINTS):
        result[f"median_error_px_high_{name}"] = _finite(np.nanmedian, errors[high, k])
        result[f"median_error_px_all_{name}"] = _finite(np.nanmedian, errors[:, k])
    return result


def _finite(reduce, values: np.ndarray) -> float | None:
    """``reduce`` (``np.nanmedian``, ``np.nanmean``) of the finite values, None where there are none."""
    values = values[np.isfinite(values)]
    return float(reduce(values)) if values.size else None


def _crop_scale(sampler: CropSampler, i: int) -> float:
    """Image pixels per crop pixel of the labelled crop of fish ``i`` (errors are reported in image pixels)."""
    from fishnb.detect.topdown import crop_transforms
    from fishnb.train.keypoint_data import true_axis_angles

    box, keypoints = sampler.index["box"][i][None], sampler.index["keypoints"][i][None]
    transform = crop_transforms(box, true_axis_angles(box, keypoints), sampler.crop_size, sampler.margin)[0]
    return float(np.hypot(transform[0, 0], transform[1, 0]))


def one_cycle(fraction: float, pct_start: float = 0.1, div: float = 25.0, final_div: float = 1e4) -> float:
    """The learning rate over its peak at ``fraction`` of a run: torch's ``OneCycleLR`` (cosine) as a function of progress.

    From ``1 / div`` up to 1 over the first ``pct_start``, then down to ``1 / (div final_div)``.
    """
    if fraction < pct_start:
        low = 1.0 / div
        return low + (1.0 - low) * (1.0 - math.cos(math.pi * fraction / pct_start)) / 2.0
    low = 1.0 / (div * final_div)
    return low + (1.0 - low) * (1.0 + math.cos(math.pi * min((fraction - pct_start) / (1.0 - pct_start), 1.0))) / 2.0


def selection_metric(held_out: CropSampler, select: str | None = None) -> str:
    """What chooses the best epoch: the median error of the held-out fish of ``select`` (``high`` or ``all``); by default
    of the ``high`` ones, or of all where none is labelled ``high``."""
    select = select or ("high" if np.any(held_out.index["quality"] == HIGH) else "all")
    return f"median_error_px_{select}"


def held_out_sampler(folder: Path) -> CropSampler:
    """Validation crops of held-out patches: boxes and axes jittered a little, as a trained detector's are."""
    return CropSampler(folder, jitter=Jitter(box_sd=0.04, angle_sd_deg=4.0, angle_outlier_share=0.05))


def load_net(checkpoint: Path) -> KeypointNet:
    """The network of a checkpoint (``best.pt``, ``last.pt``), in eval mode."""
    saved = torch.load(checkpoint, map_location="cpu", weights_only=False)
    net = KeypointNet(saved.get("width", 16))
    net.load_state_dict(saved["model"])
    return net.eval()


def train_keypoint_net(train: Path, val: Path, run: Path, epochs: int | None = 30, batch: int = 64, lr: float = 3e-3, width: int = 16,
                       seed: int = 0, minutes: float | None = None, init: Path | None = None, device: str = "cpu", log=print,
                       round_minutes: float | None = None, freeze_quality: bool = False, on_step=None, select: str | None = None) -> dict:
    """Train (or continue, from ``run/last.pt``) on ``device`` (``cpu``, ``0`` or ``cuda:0``) and return the history; see the module docstring.

    ``epochs`` with ``minutes``: the schedule runs over the epochs and
    training stops early at the time.  ``epochs=None``: a wall-clock budget
    of ``minutes``, the one-cycle schedule follows the time spent
    (:func:`one_cycle`), an epoch ends after a pass over the fish or
    ``round_minutes``, and the held-out error before training is epoch 0
    (so the best checkpoint is never worse than ``init``).
    ``freeze_quality``: the quality branch keeps its weights (no quality
    labels).  ``on_step(fraction_done)`` is called after every step.
    ``select``: see :func:`selection_metric`.
    """
    device = f"cuda:{device}" if str(device).isdigit() else str(device)
    if epochs is None and not minutes:
        raise ValueError("train_keypoint_net needs epochs or minutes")
    torch.manual_seed(seed)
    run.mkdir(parents=True, exist_ok=True)
    sampler, held_out = CropSampler(train), held_out_sampler(val)
    if not len(sampler) or not len(held_out):
        raise FishnbInputError(f"the keypoint stage needs labelled fish with at least 3 keypoints in the image, for training and held out "
                               f"(found {len(sampler)} and {len(held_out)})")
    net = KeypointNet(width).to(device)
    steps_per_epoch = max(len(sampler) // batch, 1)
    weights = quality_weights(sampler).to(device)
    metric = selection_metric(held_out, select)
    if freeze_quality:
        net.quality.requires_grad_(False)
    optimizer = torch.optim.AdamW([p for p in net.parameters() if p.requires_grad], lr=lr, weight_decay=1e-4)
    timed = epochs is None
    scheduler = None if timed else torch.optim.lr_scheduler.OneCycleLR(optimizer, max_lr=lr, total_steps=epochs * steps_per_epoch, pct_start=0.1)
    state = {"epoch": 0, "history": [], "best": None, "selection": metric}
    last = run / "last.pt"
    if last.is_file():
        checkpoint = torch.load(last, map_location="cpu", weights_only=False)
        net.load_state_dict(checkpoint["model"])
        optimizer.load_state_dict(checkpoint["optimizer"])
        if scheduler is not None:
            scheduler.load_state_dict(checkpoint["scheduler"])
        state = checkpoint["state"]
        log(f"keypoints: continuing {last} after epoch {state['epoch']}")
    elif init is not None:
        net.load_state_dict(torch.load(init, map_location="cpu", weights_only=False)["model"])
    rng = np.random.default_rng([seed, state["epoch"]])
    began = time.monotonic()
    budget = 60 * minutes if minutes else None

    validation_s = 0.0  # the last validation must end within the budget too: steps stop this much before it

    def spent() -> float:
        return (time.monotonic() - began) / budget if budget else 0.0

    def over() -> bool:
        return bool(budget) and time.monotonic() - began >= budget - validation_s

    def finish_epoch(record: dict) -> None:
        state["history"].append(record)
        log("keypoints: " + json.dumps({k: (round(v, 3) if isinstance(v, float) else v) for k, v in record.items()}))
        checkpoint = {"model": net.state_dict(), "optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict() if scheduler else None,
                      "state": state, "width": width}
        if state["best"] is None or record[metric] < state["best"][metric]:
            state["best"] = record
            torch.save(checkpoint, run / "best.pt")
        torch.save(checkpoint, run / "last.tmp")
        (run / "last.tmp").replace(last)
        (run / "history.json").write_text(json.dumps(state["history"], indent=1) + "\n")

    if timed and not state["history"]:
        finish_epoch({"epoch": 0, "train_seconds": 0.0, "elapsed_seconds": 0.0, **validate(net, held_out, device=device)})
        validation_s = time.monotonic() - began
    while timed or state["epoch"] < epochs:
        net.train()
        if freeze_quality:
            net.quality.eval()
        start, totals, steps = time.perf_counter(), {}, 0
        order = rng.permutation(len(sampler))
        for step in range(steps_per_epoch):
            if timed:
                for group in optimizer.param_groups:
                    group["lr"] = lr * one_cycle(spent())
            crops, target, states, quality = (t.to(device) for t in batch_of(sampler, order[step * batch : (step + 1) * batch], rng))
            loss, parts = keypoint_loss(net(crops), target, states, quality, weights)
            optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 5.0)
            optimizer.step()
            if scheduler is not None:
                scheduler.step()
            steps += 1
            for key, value in parts.items():
                totals[key] = totals.get(key, 0.0) + value
            if on_step is not None:
                on_step(spent())
            if (step + 1) % 50 == 0:
                log(f"keypoints: epoch {state['epoch'] + 1} step {step + 1}/{steps_per_epoch} loss {loss.item():.3f} ({time.perf_counter() - start:.0f} s)")
            if over() or round_minutes and time.perf_counter() - start > 60 * round_minutes:
                break
        state["epoch"] += 1
        record = {"epoch": state["epoch"], **{key: value / steps for key, value in totals.items()}, "train_seconds": round(time.perf_counter() - start, 1),
                  "elapsed_seconds": round(time.monotonic() - began, 1), **validate(net, held_out, device=device)}
        finish_epoch(record)
        if over():
            log("keypoints: time budget reached")
            break
    return state


def box_margins_of(datasets: list, minimum: int = 20) -> dict | None:
    """:func:`fishnb.detect.topdown.fit_box_margins` on the ``high`` fish (all fish, where none has a quality label) of
    labelled datasets (folders or images) whose five keypoints are all visible; None with fewer than ``minimum`` such
    fish (the model then keeps the detector's boxes)."""
    items = labelled_images(datasets)
    graded = any(bool(np.any(item.quality >= 0)) for item in items)
    fish = [(item.keypoints_px[i], item.boxes_px[i]) for item in items for i in range(len(item))
            if (item.quality[i] == HIGH or not graded) and (item.visibility[i] == 2).all()]
    if len(fish) < minimum:
        return None
    return fit_box_margins(np.stack([k for k, _ in fish]), np.stack([b for _, b in fish]))


def export_keypoint_onnx(checkpoint: Path, out: Path, training: dict | None = None, box_margins: dict | None = None, sd_scale: float = 1.0) -> Path:
    """The ONNX model of a checkpoint, with the crop geometry, the boxes' margins around the keypoints and the
    factor that makes its standard deviations match held-out errors (``sd_scale``) in its metadata."""
    import onnx

    net = load_net(checkpoint)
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
