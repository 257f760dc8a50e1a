"""The measurement pipeline on a GPU: pairs per second and the split per stage, with onnxruntime's CUDA provider.

    python benchmarks/gpu.py [--json OUT.json] [--pairs DIR ...] [--lanes N] [--repeat R]

The CUDA execution provider comes with ``onnxruntime-gpu``, which replaces
``onnxruntime`` (the same ``onnxruntime`` module; never install both):
``pip uninstall -y onnxruntime && pip install onnxruntime-gpu`` at the
version of ``environment.txt``.  Both networks then run on the GPU (both
images of a pair in one batch, inputs and outputs through I/O binding) and
``measure_pairs`` runs ``N`` pairs at once (lanes, :mod:`fishnb.lanes`:
one pair decodes and measures while another's networks run; default 2).  The pairs (default: the embedded sample's datasets) run once to
warm up (compilation, cuDNN's algorithm search), then ``R`` times timed;
``gpu_pairs_per_s`` goes to ``OUT.json`` with the split per stage and, as
the baseline measured in the same run, the same pipeline on the CPU
provider over the first few pairs.

Without a CUDA provider the script says so, runs that CPU baseline alone
(so that it is checked anywhere) and writes no ``gpu_`` key.
"""

import argparse
import json
import sys
import time
from pathlib import Path

import onnxruntime as ort

import fishnb  # noqa: F401  (float64)
from fishnb.formats.rig_file import load_rig
from fishnb.output import write_json
from fishnb.resources import SAMPLE
from fishnb.stereo.run import OnnxDetector, find_pairs, measure_pairs
from fishnb.timing import StageTimer

CUDA = "CUDAExecutionProvider"
CPU = "CPUExecutionProvider"


def _datasets(folders: list[Path]) -> list[tuple[object, list]]:
    return [(load_rig(folder / "rig.json"), find_pairs(folder)) for folder in folders]


def pipeline_rate(datasets, detector: OnnxDetector, repeat: int, limit: int | None = None) -> tuple[float, StageTimer, int]:
    """Pairs per second of ``measure_pairs`` in the detector's lanes (after one warm-up pass), its stage timer and the pairs timed."""
    chosen = [(rig, pairs[:limit]) for rig, pairs in datasets]
    for rig, pairs in chosen:
        measure_pairs(rig, pairs, detector, progress=False)
    timer, count, start = StageTimer(), 0, time.perf_counter()
    for _ in range(repeat):
        for rig, pairs in chosen:
            measure_pairs(rig, pairs, detector, timer=timer, progress=False)
            count += len(pairs)
    return count / (time.perf_counter() - start), timer, count


def split(timer: StageTimer, pairs: int) -> dict:
    """Milliseconds per pair of every stage (summed over the threads that ran it; stages overlap)."""
    return {name: round(1e3 * seconds / pairs, 2) for name, seconds in sorted(timer.seconds.items(), key=lambda item: -item[1]) if name != "keypoints fish"}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", type=Path, help="write the gpu_ keys here (only with a CUDA provider)")
    parser.add_argument("--pairs", type=Path, nargs="*", help="pair folders with a rig.json (default: the embedded sample)")
    parser.add_argument("--lanes", type=int, default=None, help="pairs at once on the GPU (default 2)")
    parser.add_argument("--repeat", type=int, default=3, help="timed passes over the pairs")
    parser.add_argument("--cpu-pairs", type=int, default=4, help="pairs per folder of the CPU baseline")
    args = parser.parse_args(argv)
    folders = args.pairs or sorted(p for p in SAMPLE.iterdir() if (p / "rig.json").is_file() and (p / "images").is_dir())
    datasets = _datasets(folders)
    cpu_rate, cpu_timer, cpu_pairs = pipeline_rate(datasets, OnnxDetector(providers=[CPU]), 1, args.cpu_pairs)
    print(f"CPU provider: {cpu_rate:.2f} pairs/s over {cpu_pairs} pairs; ms per pair: {json.dumps(split(cpu_timer, cpu_pairs))}")
    if CUDA not in ort.get_available_providers():
        print(f"no CUDA execution provider in this onnxruntime ({ort.__version__}, providers {', '.join(ort.get_available_providers())}): "
              "install onnxruntime-gpu in place of onnxruntime on a machine with an NVIDIA GPU; no gpu_ keys written")
        return 0
    if hasattr(ort, "preload_dlls"):  # onnxruntime-gpu: load CUDA and cuDNN from the nvidia-* wheels of its [cuda,cudnn] extras
        ort.preload_dlls()
    detector = OnnxDetector(providers=[CUDA, CPU], lanes=args.lanes)
    running = {detector.model.providers[0], detector.keypoint_model.session.get_providers()[0]}
    if running != {CUDA}:
        print(f"the CUDA provider did not start (the networks run on {', '.join(sorted(running))}; see onnxruntime's warnings above): no gpu_ keys written")
        return 1
    rate, timer, pairs = pipeline_rate(datasets, detector, args.repeat)
    stages = split(timer, pairs)
    print(f"CUDA provider: {rate:.2f} pairs/s over {pairs} pairs ({detector.lanes} lanes), "
          f"{rate / cpu_rate:.1f}x the CPU provider; ms per pair: {json.dumps(stages)}")
    if args.json:
        results = {"gpu_pairs_per_s": round(rate, 2), "gpu_cpu_baseline_pairs_per_s": round(cpu_rate, 3), "gpu_speedup_vs_cpu": round(rate / cpu_rate, 2),
                   "gpu_lanes": detector.lanes, "gpu_pairs_timed": pairs, "gpu_onnxruntime": ort.__version__}
        results.update({f"gpu_{name.replace(' ', '_')}_ms_per_pair": ms for name, ms in stages.items()})
        print(f"wrote {write_json(args.json, results)}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
