"""Speed of the synthetic aquarium: full-size (2448x2048) stereo pairs per second, written to disk.

``synth_pairs_per_s`` is the steady-state rate of ``fishnb synth`` with its
default two worker processes writing PNG pairs: the time of ``2n`` pairs minus
that of ``n`` pairs, so process start, JIT compilation and texture making
cancel out; ``synth_pairs_per_s_1worker`` the same in one process (image
encoding on a background thread), ``synth_pairs_per_s_jpg`` with JPEG files.
``synth_cold_start_s`` is one pair from a cold start of this process.  The
baseline measured in the same run is the cost of only encoding and writing
two PNG images as ``fishnb synth`` does (``synth_png_write_s_per_pair``).
"""

import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from fishnb.synth.dataset import SynthOptions, image_params, synthesize, texture_bank
from fishnb.synth.rig import SENSOR_SIZE
from fishnb.validate import read_image


def _seconds(out: Path, options: SynthOptions, workers: int) -> float:
    start = time.perf_counter()
    synthesize(out, options, overwrite=True, progress=False, workers=workers)
    return time.perf_counter() - start


def _steady_rate(out: Path, pairs: int, image_format: str, workers: int) -> float:
    short = _seconds(out, SynthOptions(pairs=pairs, seed=1, image_format=image_format), workers)
    long = _seconds(out, SynthOptions(pairs=2 * pairs, seed=1, image_format=image_format), workers)
    return pairs / max(long - short, 1e-9)


def run(quick: bool = False) -> dict:
    pairs = 4 if quick else 12
    results = {}
    with tempfile.TemporaryDirectory() as folder:
        out = Path(folder) / "ds"
        results["synth_cold_start_s"] = round(_seconds(out, SynthOptions(pairs=1, seed=1, image_format="jpg"), 1), 3)
        results["synth_pairs_per_s"] = round(_steady_rate(out, pairs, "png", 2), 3)
        results["synth_png_mb_per_image"] = round(np.mean([p.stat().st_size for p in (out / "images" / "left").glob("*.png")]) / 1e6, 2)
        image = read_image(next((out / "images" / "left").glob("*.png")))
        texture_bank(1, SENSOR_SIZE[0]).fill()
        results["synth_pairs_per_s_1worker"] = round(_steady_rate(out, pairs, "png", 1), 3)
        results["synth_pairs_per_s_jpg"] = round(_steady_rate(out, pairs, "jpg", 2), 3)
        params = image_params(SynthOptions())
        start = time.perf_counter()
        for i in range(2 * pairs):
            cv2.imwrite(str(Path(folder) / f"baseline{i % 2}.png"), image, params)
        results["synth_png_write_s_per_pair"] = round((time.perf_counter() - start) / pairs, 4)
    return results


if __name__ == "__main__":
    import json

    print(json.dumps(run(quick=True), indent=1))
