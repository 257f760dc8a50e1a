"""``fishnb ablate``: the paper's ablation, all 8 combinations of Qu, Te, Di per scene, without and with Kp."""

from pathlib import Path

from fishnb.cli.common import claim
from fishnb.cli.detector import add_detector_options, detector, pipeline_config

PARSER = dict(
    help="the paper's ablation: all 8 combinations of Qu, Te, Di per scene, without and with Kp",
    description="Run all 8 on/off combinations of the quality filter (Qu), template refinement (Te) and the "
    "direction filter (Di), each without and with the keypoint stage (Kp), on synthetic datasets and compare "
    "bad matches and length RMSE with the ground truth.",
)


def add_arguments(p) -> None:
    p.add_argument("datasets", nargs="+", type=Path, help="dataset folders in the synthetic layout (scene from meta.json)")
    add_detector_options(p)
    p.add_argument("--out", required=True, type=Path, help="output folder: ablation.csv, measurements.csv, figures, timings.json")


def run(args, timer) -> int:
    import pandas as pd

    from fishnb.evaluate import ablate, ablation_text, detect_dataset, scene_confusion
    from fishnb.results import write_ablation

    summaries, measurements, confusions = [], [], []
    with claim(args, args.out, folder=True):
        for folder in args.datasets:
            cache = detect_dataset(folder, detector(args, folder), timer, lanes=args.lanes)
            rows, measured = ablate([cache], pipeline_config(args), timer=timer)
            summaries.append(rows)
            measurements.append(measured)
            confusions.append((cache.scene, scene_confusion(cache)))
            # Everything so far is written after each dataset: an interrupted run keeps the datasets it finished.
            write_ablation(args.out, pd.concat(summaries, ignore_index=True), pd.concat(measurements, ignore_index=True), confusions)
        timer.write_json(args.out / "timings.json")
    print(ablation_text(pd.concat(summaries, ignore_index=True)))
    print(f"-> {args.out}/ablation.csv, measurements.csv, quality_confusion[_counts].csv, ablation_*.png, timings.json")
    return 0
