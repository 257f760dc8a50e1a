"""Detector speed at the 1024 input: network vs pre/post-processing, per image.

A stereo pair runs as one batch of two (how fishnb.detect runs pairs);
``detect_ms_per_image`` is letterbox + network + decoding/NMS divided by two,
``detect_prepost_share`` the pre- plus post-processing time over the network
time (goal <= 0.10).  Baselines in the same run: the full 1024 x 1024 square
letterbox instead of the stride-multiple rectangle, and one image as a batch
of one.  Image reading (JPEG/PNG decoding) is reported apart.
"""

import time
from pathlib import Path

import numpy as np

from fishnb.detect import detect_arrays, load_detector, read_image
from fishnb.detect.model import SHIPPED_MODEL
from fishnb.timing import StageTimer

SAMPLE = Path(__file__).resolve().parents[1] / "data" / "sample"


def _pair() -> tuple[list[np.ndarray], float | None]:
    """A sample stereo pair (or a noise pair at the camera size) and the seconds to read one image."""
    images = sorted((SAMPLE / "images" / "left").glob("*"))[:1] + sorted((SAMPLE / "images" / "right").glob("*"))[:1]
    if len(images) < 2:
        rng = np.random.default_rng(0)
        return [rng.integers(0, 256, (2048, 2448, 3), dtype=np.uint8) for _ in range(2)], None
    start = time.perf_counter()
    pair = [read_image(path) for path in images]
    return pair, (time.perf_counter() - start) / 2


def _stage_ms(model, images, **options) -> dict:
    """Milliseconds per image of each stage for one call on ``images``."""
    timer = StageTimer()
    detect_arrays(model, images, timer=timer, **options)
    return {stage: 1000 * seconds / len(images) for stage, seconds in timer.seconds.items()}


def _median(records: list[dict]) -> dict:
    return {stage: float(np.median([r[stage] for r in records])) for stage in records[0]}


def run(quick: bool, model_path: Path = SHIPPED_MODEL) -> dict:
    if not Path(model_path).is_file():
        return {"detect_skipped": f"no model at {model_path}"}
    model = load_detector(model_path)
    pair, read_s = _pair()
    setups = {"pair": (pair, {}), "square": (pair, {"rect": False}), "single": ([pair[0]], {})}
    for images, options in setups.values():
        detect_arrays(model, images, **options)  # warm-up: onnxruntime allocates on the first call
    # Rounds alternate the set-ups, so a busy moment of a shared machine hits them alike; medians per stage.
    records = {name: [] for name in setups}
    for _ in range(3 if quick else 10):
        for name, (images, options) in setups.items():
            records[name].append(_stage_ms(model, images, **options))
    rect, square, single = (_median(records[name]) for name in setups)
    prepost = rect["preprocess"] + rect["postprocess"]
    return {
        "detect_providers": ",".join(model.providers),
        "detect_ms_per_image": round(sum(rect.values()), 1),
        "detect_network_ms_per_image": round(rect["network"], 1),
        "detect_preprocess_ms_per_image": round(rect["preprocess"], 2),
        "detect_postprocess_ms_per_image": round(rect["postprocess"], 2),
        "detect_prepost_share": round(prepost / rect["network"], 4),
        "detect_read_ms_per_image": round(1000 * read_s, 1) if read_s is not None else None,
        "detect_square_input_ms_per_image": round(sum(square.values()), 1),
        "detect_rect_speedup_vs_square": round(sum(square.values()) / sum(rect.values()), 3),
        "detect_batch1_ms_per_image": round(sum(single.values()), 1),
    }
