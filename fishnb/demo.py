"""``fishnb demo``: the whole pipeline on the embedded sample, end to end.

1. lengths from the sample's stereo keypoints, checked against their truth;
2. detection with the shipped model on both scenes, then matching,
   refinement, filters and lengths in all 8 Qu/Te/Di combinations - the
   paper's ablation, against the ground truth;
3. the multi-session sample measured with the default pipeline, and growth
   statistics over its sessions.

Everything lands in one folder; a short summary is printed at the end.
"""

from dataclasses import replace
from pathlib import Path

import pandas as pd

from fishnb.evaluate import ablate, ablation_text, detect_dataset, read_truth, scene_confusion, true_session_medians
from fishnb.formats.rig_file import load_rig
from fishnb.growth import GrowthOptions, analyse_growth, check_measurements, place_in_time
from fishnb.growth.report import growth_fit_dict, summary_lines
from fishnb.lengths import measure_lengths, read_keypoints
from fishnb.output import write_table
from fishnb.resources import SAMPLE
from fishnb.results import write_ablation, write_growth_outputs
from fishnb.stereo.config import PipelineConfig
from fishnb.stereo.run import OnnxDetector, find_pairs, measure_pairs
from fishnb.timing import StageTimer

SCENES = ("noBG", "wBG")


def _say(step: str) -> None:
    print(f"\n== {step}", flush=True)


def demo_lengths(out: Path, timer: StageTimer) -> dict:
    """``fishnb lengths`` on the sample keypoints; returns the largest error against the true lengths."""
    with timer.stage("lengths"):
        rig = load_rig(SAMPLE / "rig.json")
        lengths = measure_lengths(rig, read_keypoints(SAMPLE / "keypoints.csv"))
        write_table(lengths, out / "lengths.csv")
        truth = pd.read_csv(SAMPLE / "lengths_true.csv").set_index("fish")["length_mm"]
        error = (lengths.set_index("fish")["length_mm"] - truth).abs()
    print(f"{lengths['length_mm'].notna().sum()} fish from keypoints, largest error against the truth {error.max():.2e} mm -> {out / 'lengths.csv'}")
    return {"lengths_max_error_mm": float(error.max())}


def demo_ablation(out: Path, detector, timer: StageTimer) -> pd.DataFrame:
    """Detect the scene samples once, run all 8 combinations, write the tables and figures."""
    caches = [detect_dataset(SAMPLE / scene, detector, timer) for scene in SCENES]
    ablation, rows = ablate(caches, timer=timer)
    write_ablation(out / "ablation", ablation, rows, [(c.scene, scene_confusion(c)) for c in caches])
    print(ablation_text(ablation))
    return ablation


def demo_growth(out: Path, detector, options: GrowthOptions, timer: StageTimer):
    """Measure the multi-session sample and fit growth over its sessions."""
    folder = SAMPLE / "sessions"
    # All matched fish are kept here; the growth step applies the filters (Qu, Di and the keypoint stage's reprojection limit).
    rows = measure_pairs(load_rig(folder / "rig.json"), find_pairs(folder), detector, out / "sessions_measurements.csv",
                         replace(PipelineConfig().with_components("none"), keypoint_limit=False), timer, progress=True, resume=False)
    limit = getattr(detector.keypoint_model, "max_reprojection_px", None)
    if options.filters.max_reprojection_px is None and limit is not None:  # the keypoint stage's limit, as fishnb measure applies it
        options = replace(options, filters=replace(options.filters, max_reprojection_px=limit))
    with timer.stage("growth"):
        table = place_in_time(check_measurements(rows, str(out / "sessions_measurements.csv")))
        analysis = analyse_growth(table, options)
        write_growth_outputs(analysis, out / "growth")
        check = sessions_against_truth(analysis, read_truth(folder / "truth.csv"))
        write_table(check, out / "growth" / "sessions_vs_truth.csv")
    print("\n".join(summary_lines(analysis)))
    print("session medians against the truth (fish high in both images, truth.csv):")
    for row in check.itertuples():
        print(f"  {row.session}: measured {row.median_mm:.1f} mm ({row.n_tracks} tracks), true {row.true_median_mm:.1f} mm ({row.n_fish} fish), "
              f"off by {row.error_mm:+.1f} mm")
    return analysis, check


def sessions_against_truth(analysis, truth: pd.DataFrame) -> pd.DataFrame:
    """The analysis' session medians beside :func:`fishnb.evaluate.true_session_medians`, with the difference."""
    measured = analysis.overall.sessions[["session", "n_tracks", "median_mm", "in_fit"]].astype({"session": str})
    table = measured.merge(true_session_medians(truth), on="session", how="outer")
    return table.assign(error_mm=table["median_mm"] - table["true_median_mm"])


def run_demo(out: str | Path = "fishnb-demo", model=None, growth_options: GrowthOptions = GrowthOptions(), timer: StageTimer | None = None,
             keypoint_model=None) -> dict:
    """Run the demo into ``out``; returns the headline numbers (``keypoint_model`` as :class:`OnnxDetector` takes it)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    timer = timer or StageTimer()
    _say("1/3 lengths from stereo keypoints (data/sample/keypoints.csv)")
    results = demo_lengths(out, timer)
    detector = OnnxDetector(model, keypoint_model=keypoint_model)
    _say("2/3 detect, match, refine, filter, triangulate: the 8 Qu/Te/Di combinations on both scenes")
    ablation = demo_ablation(out, detector, timer)
    default = ablation[(ablation.Kp == PipelineConfig.keypoint_stage) & ablation.Qu & ~ablation.Te & ablation.Di].set_index("scene")
    results.update({f"{scene}_{key}": float(default.loc[scene, key]) for scene in default.index for key in ("rmse_mm", "bad_match_pct", "n_measured")})
    _say("3/3 growth over the sample's sessions")
    analysis, check = demo_growth(out, detector, growth_options, timer)
    fit = growth_fit_dict(analysis)
    results["sessions_fitted"] = int(check["in_fit"].fillna(False).astype(bool).sum())
    results["session_median_max_error_mm"] = float(check.loc[check["in_fit"].fillna(False).astype(bool), "error_mm"].abs().max()) if results["sessions_fitted"] else None
    results.update({key: fit.get(key) for key in ("model", "n_sessions", "n_sessions_total", "span_days", "L_inf_mm", "L_inf_mm_sd", "k_per_day", "k_per_day_sd",
                                                  "linear_slope_mm_per_day", "linear_slope_mm_per_day_sd")})
    results["growth_warnings"] = fit.get("warnings", [])
    timer.write_json(out / "timings.json")
    return results
