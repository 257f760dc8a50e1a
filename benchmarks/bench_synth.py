"""Speed of the synthetic aquarium: full-size stereo pairs per second, written to disk.

``synth_pairs_per_s`` renders and writes full-size (2448x2048) PNG pairs in
steady state (JIT compiled, textures made); ``synth_pairs_per_s_jpg`` the same
with JPEG files; ``synth_first_pair_s`` is a cold start in this process (JIT
compile and texture making).  The baseline measured in the same run is the
cost of only encoding and writing two PNG images (``synth_png_write_s_per_pair``),
which bounds what any renderer could reach through the same writer.
"""

import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from fishnb.synth.dataset import SynthOptions, synthesize, texture_bank
from fishnb.synth.rig import SENSOR_SIZE
from fishnb.timing import StageTimer


def _rate(out: Path, options: SynthOptions) -> tuple[float, StageTimer]:
    timer = StageTimer()
    start = time.perf_counter()
    synthesize(out, options, overwrite=True, progress=False, timer=timer)
    return options.pairs / (time.perf_counter() - start), timer


def run(quick: bool = False) -> dict:
    pairs = 3 if quick else 10
    results = {}
    with tempfile.TemporaryDirectory() as folder:
        out = Path(folder) / "ds"
        start = time.perf_counter()
        synthesize(out, SynthOptions(pairs=1, seed=1, image_format="jpg"), overwrite=True, progress=False)
        results["synth_first_pair_s"] = round(time.perf_counter() - start, 3)
        texture_bank(1, SENSOR_SIZE[0]).fill()
        for fmt, key in (("png", "synth_pairs_per_s"), ("jpg", "synth_pairs_per_s_jpg")):
            rate, timer = _rate(out, SynthOptions(pairs=pairs, seed=1, image_format=fmt))
            results[key] = round(rate, 3)
            if fmt == "png":
                for stage, seconds in timer.seconds.items():
                    results[f"{stage.replace('/', '_')}_s_per_pair"] = round(seconds / pairs, 4)
        image = cv2.imread(str(next((out / "images" / "left").glob("*.jpg"))))
        params = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY]
        start = time.perf_counter()
        for i in range(2 * pairs):
            cv2.imwrite(str(Path(folder) / f"baseline{i % 2}.png"), image, params)
        results["synth_png_write_s_per_pair"] = round((time.perf_counter() - start) / pairs, 4)
        results["synth_png_mb_per_image"] = round(np.mean([p.stat().st_size for p in (out / "images" / "left").glob("*.png")]) / 1e6, 2)
    return results


if __name__ == "__main__":
    import json

    print(json.dumps(run(quick=True), indent=1))
