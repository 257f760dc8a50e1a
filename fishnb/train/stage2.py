"""Stage 2: only the quality head learns, every other weight frozen (paper Sec. 3.1).

Ultralytics' augmentations keep class, box and keypoints of each fish in step
but would drop a per-fish quality label, so this stage has its own loop over
un-augmented images, letterboxed exactly as at inference (the stride-multiple
rectangle of :func:`fishnb.detect.letterbox.fit_batch`).  With the network
frozen (eval mode, no gradients) its head inputs and ultralytics'
task-aligned assignment of anchors to fish do not change between epochs, so
both are computed once per image and cached (feature maps as float16); each
epoch then runs only the quality branch, in train mode, with cross entropy
over the foreground anchors, each labelled with the quality of the fish it was
assigned to.
"""

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from ultralytics.cfg import get_cfg
from ultralytics.utils.loss import v8DetectionLoss

from fishnb.detect.letterbox import Letterbox, fit_batch, to_blob
from fishnb.keypoints import QUALITY_CLASSES
from fishnb.train.dataset import LabelledImage, read_colour
from fishnb.train.head import QualityPose, quality_logits


@dataclass
class CachedImage:
    """The frozen network's head inputs for one image and its labelled foreground anchors."""

    feats: list[torch.Tensor]  # per scale (C, H, W) float16
    anchors: torch.Tensor  # (m,) foreground anchor indices
    quality: torch.Tensor  # (m,) quality index of the fish each anchor was assigned to


def _targets(item: LabelledImage, box: Letterbox, batch_index: int) -> dict:
    """Ultralytics' batch targets of one image: normalised centre-xywh boxes in the letterboxed input."""
    corners = box.to_input(item.boxes_px.reshape(-1, 2, 2))
    size = np.array(box.input_size, dtype=np.float64)
    xywh = np.concatenate([(corners[:, 0] + corners[:, 1]) / 2, corners[:, 1] - corners[:, 0]], axis=1) / np.tile(size, 2)
    n = len(item)
    return {
        "batch_idx": torch.full((n,), batch_index, dtype=torch.float32),
        "cls": torch.zeros((n, 1), dtype=torch.float32),
        "bboxes": torch.as_tensor(xywh, dtype=torch.float32),
    }


@torch.no_grad()
def cache_features(model, items: list[LabelledImage], input_size: int, batch: int = 8, device: str = "cpu", log=print) -> list[CachedImage]:
    """Run the frozen network once over ``items`` and keep what the quality loop needs."""
    model.eval()
    criterion = v8DetectionLoss(_with_hyp(model))
    cached = []
    start = time.perf_counter()
    for first in range(0, len(items), batch):
        chunk = items[first : first + batch]
        boxes = fit_batch([item.size for item in chunk], (input_size, input_size), int(max(model.stride)))
        images = [box.apply(read_colour(item)) for box, item in zip(boxes, chunk)]
        blob = torch.from_numpy(to_blob(images)).to(device)
        _, preds = model(blob)
        parts = [_targets(item, box, b) for b, (item, box) in enumerate(zip(chunk, boxes))]
        targets = {key: torch.cat([p[key] for p in parts]).to(device) for key in parts[0]}
        (fg_mask, target_gt_idx, *_), _, _ = criterion.get_assigned_targets_and_loss(preds, targets)
        for b, item in enumerate(chunk):
            anchors = torch.nonzero(fg_mask[b]).flatten().cpu()
            quality = torch.as_tensor(item.quality, dtype=torch.long)[target_gt_idx[b].cpu()[anchors]] if len(item) else anchors
            cached.append(CachedImage([f[b].to("cpu", torch.float16) for f in preds["feats"]], anchors, quality))
        log(f"stage 2: cached {len(cached)}/{len(items)} images ({time.perf_counter() - start:.0f} s)")
    return cached


def _with_hyp(model):
    """Ultralytics' loss reads its gains from ``model.args`` as attributes; checkpoints keep them as a dict."""
    if isinstance(getattr(model, "args", None), dict):
        model.args = get_cfg(overrides={k: v for k, v in model.args.items() if k in ("box", "cls", "dfl", "pose", "kobj")})
    return model


def train_quality_head(
    head: QualityPose,
    cached: list[CachedImage],
    epochs: int = 30,
    batch: int = 16,
    lr: float = 1e-3,
    weight_decay: float = 5e-4,
    seed: int = 0,
    device: str = "cpu",
    balance: bool = False,
    log=print,
) -> list[dict]:
    """Train ``head.cv5`` alone on cached features; returns one record (loss, accuracy) per epoch.

    AdamW with a cosine-decaying learning rate; the loss is the mean cross
    entropy over all labelled foreground anchors of a batch (the paper's), or
    with ``balance`` each class weighted by ``n / (3 n_class)`` so that the
    rarer ``low`` and ``high`` fish count as much as the many ``medium`` ones.
    """
    generator = torch.Generator().manual_seed(seed)
    branch = head.cv5.to(device)
    optimizer = torch.optim.AdamW(branch.parameters(), lr=lr, weight_decay=weight_decay)
    steps = epochs * -(-len(cached) // batch)
    scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, max(steps, 1))
    loss_fn = torch.nn.CrossEntropyLoss(weight=class_weights(cached).to(device) if balance else None, ignore_index=-1)
    history = []
    for epoch in range(epochs):
        branch.train()
        start, total, correct, count = time.perf_counter(), 0.0, 0, 0
        for indices in torch.randperm(len(cached), generator=generator).split(batch):
            chunk = [cached[i] for i in indices]
            feats = [torch.stack([c.feats[s] for c in chunk]).to(device, torch.float32) for s in range(len(chunk[0].feats))]
            logits = quality_logits(branch, feats)  # (B, 3, A)
            picked = torch.cat([logits[b, :, c.anchors].T for b, c in enumerate(chunk)])
            target = torch.cat([c.quality for c in chunk]).to(device)
            if not len(target):
                continue
            loss = loss_fn(picked, target)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            scheduler.step()
            labelled = target >= 0
            total += loss.item() * int(labelled.sum())
            correct += int((picked.argmax(1) == target)[labelled].sum())
            count += int(labelled.sum())
        record = {"epoch": epoch + 1, "loss": total / max(count, 1), "anchor_accuracy": correct / max(count, 1), "seconds": time.perf_counter() - start}
        history.append(record)
        log(f"stage 2: epoch {epoch + 1}/{epochs} loss {record['loss']:.4f} anchor accuracy {record['anchor_accuracy']:.3f}")
    branch.eval()
    return history


def class_weights(cached: list[CachedImage]) -> torch.Tensor:
    """``n / (3 n_class)`` over the labelled foreground anchors (1 for a class that never occurs)."""
    labels = torch.cat([c.quality for c in cached])
    counts = torch.bincount(labels[labels >= 0], minlength=len(QUALITY_CLASSES)).float()
    return torch.where(counts > 0, counts.sum() / (len(QUALITY_CLASSES) * counts.clamp(min=1)), torch.ones_like(counts))


def save_quality_head(head: QualityPose, path: Path, history: list[dict]) -> None:
    """The quality branch's weights (``cv5.*``) and its training history."""
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"cv5": head.cv5.state_dict(), "classes": QUALITY_CLASSES}, path)
    path.with_suffix(".json").write_text(json.dumps(history, indent=1) + "\n")


def load_quality_head(head: QualityPose, path: Path) -> None:
    head.cv5.load_state_dict(torch.load(path, map_location="cpu", weights_only=True)["cv5"])


def anchor_quality_counts(cached: list[CachedImage]) -> dict:
    """How many foreground anchors carry each quality label (to report the class mix stage 2 saw)."""
    labels = torch.cat([c.quality for c in cached]).numpy()
    counts = np.bincount(labels[labels >= 0], minlength=len(QUALITY_CLASSES))
    return dict(zip(QUALITY_CLASSES, map(int, counts)))


def quality_stage(stage1_weights: Path, out: Path, items: list[LabelledImage], input_size: int, epochs: int = 30, batch: int = 16,
                  lr: float = 1e-3, seed: int = 0, device: str = "cpu", balance: bool = False, start_weights: Path | None = None,
                  log=print) -> dict:
    """Stage 2 from a stage-1 checkpoint: attach the quality head (from ``start_weights`` when given), train it on
    ``items`` and save it to ``out``; returns what the summary reports.  No ``items``: the head is saved as it starts."""
    from ultralytics import YOLO

    from fishnb.train.head import attach_quality_head

    start = time.perf_counter()
    yolo = YOLO(stage1_weights)
    head = attach_quality_head(yolo.model)
    if start_weights is not None and Path(start_weights).is_file():
        load_quality_head(head, start_weights)
    cached = cache_features(yolo.model, items, input_size, device=device, log=log) if items else []
    cache_seconds = time.perf_counter() - start
    history = train_quality_head(head, cached, epochs, batch, lr, seed=seed, device=device, balance=balance, log=log) if cached else []
    save_quality_head(head, out, history)
    return {
        "images": len(items),
        "input_size": input_size,
        "epochs": epochs if cached else 0,
        "class_balanced": balance,
        "foreground_anchors": anchor_quality_counts(cached) if cached else {},
        "cache_seconds": round(cache_seconds, 1),
        "seconds": round(time.perf_counter() - start, 1),
        "final": history[-1] if history else None,
        "history": history,
    }
