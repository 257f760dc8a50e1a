"""Stage 1: boxes, keypoints and backbone, with ultralytics' own trainer (paper Sec. 3.1).

The model is built from ultralytics' ``yolo11{scale}-pose.yaml`` (no weights
to download) with one class and five keypoints; training uses ultralytics'
recommended settings (AdamW chosen by ``optimizer=auto`` for short runs,
warm-up epochs, flips, colour-space, scale and translation augmentation,
mosaic), with AMP and plots off so that nothing is fetched.  The quality head
does not exist yet: stage 2 adds it.
"""

import time
from pathlib import Path

from ultralytics import YOLO


def train_stage1(
    data_yaml: Path,
    out: Path,
    scale: str = "n",
    imgsz: int = 640,
    epochs: int = 30,
    batch: int = 16,
    device: str = "cpu",
    workers: int = 2,
    seed: int = 0,
    resume: bool = False,
    init: Path | None = None,
    callbacks: dict | None = None,
    **overrides,
) -> tuple[Path, float]:
    """Train; returns the path of the best checkpoint and the wall time in seconds.

    From scratch, or from the weights of an earlier stage-1 checkpoint
    ``init`` (a new schedule: decay, mosaic off at the end; no warm-up by
    default, since ultralytics' warm-up starts the biases at a learning rate
    of 0.1, which throws trained weights away).
    ``overrides`` go to ultralytics' trainer unchanged (e.g. ``close_mosaic``,
    ``patience``, ``lr0``, ``time``: a budget in hours).  ``resume`` continues
    ``out/stage1/weights/last.pt``.  ``callbacks``: ``{event: function}`` of
    ultralytics' trainer (``on_train_batch_end``, ...).
    """
    run = out / "stage1"
    start = time.perf_counter()
    if resume:
        model = YOLO(run / "weights" / "last.pt")
        model.train(resume=True)
    else:
        model = YOLO(init if init is not None else f"yolo11{scale}-pose.yaml", task="pose")
        for event, function in (callbacks or {}).items():
            model.add_callback(event, function)
        if init is not None:
            overrides.setdefault("warmup_epochs", 0)
        settings = dict(
            data=str(data_yaml),
            epochs=epochs,
            imgsz=imgsz,
            batch=batch,
            device=device,
            workers=workers,
            seed=seed,
            project=str(out.resolve()),  # ultralytics puts a relative project under its runs folder
            name="stage1",
            exist_ok=True,
            pretrained=str(init) if init is not None else False,  # False would drop init's weights
            amp=False,
            plots=False,
            verbose=True,
        )
        model.train(**{**settings, **overrides})
    best = run / "weights" / "best.pt"
    if not best.is_file():
        best = run / "weights" / "last.pt"
    return best, time.perf_counter() - start

