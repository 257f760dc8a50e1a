"""``fishnb demo``: the whole pipeline on the embedded sample, with a summary."""

from pathlib import Path

from fishnb.cli.common import claim
from fishnb.cli.detector import add_keypoint_model_option

PARSER = dict(
    help="the whole pipeline on the embedded sample (under a minute)",
    description="Lengths from stereo keypoints; detection, matching, refinement, filters and lengths in all 8 "
    "Qu/Te/Di combinations on both sample scenes, against the ground truth; growth over the sample's sessions.",
)


def add_arguments(p) -> None:
    p.add_argument("--out", type=Path, default=Path("fishnb-demo"), help="output folder (default %(default)s)")
    p.add_argument("--model", type=Path, default=None, help="ONNX detector or a model folder from fishnb train (default: the shipped one)")
    add_keypoint_model_option(p)


def run(args, timer) -> int:
    import time

    from fishnb.demo import run_demo

    start = time.perf_counter()
    with claim(args, args.out, folder=True):
        results = run_demo(args.out, args.model, timer=timer, keypoint_model=args.keypoint_model)
    print(f"\n== fishnb demo done in {time.perf_counter() - start:.0f} s -> {args.out}/")
    for scene in ("noBG", "wBG"):
        if f"{scene}_rmse_mm" in results:
            print(f"  {scene}, Qu+Di: length RMSE {results[f'{scene}_rmse_mm']:.2f} mm, bad matches {results[f'{scene}_bad_match_pct']:.1f} %, "
                  f"{results[f'{scene}_n_measured']:.0f} fish measured")
    print("  " + growth_headline(results))
    if results.get("session_median_max_error_mm") is not None:
        print(f"  {results['sessions_fitted']} sessions in the fit, their medians at most {results['session_median_max_error_mm']:.1f} mm "
              "from the true median of the fish high in both images")
    if not args.timings:
        print(timer.report())
    return 0


def growth_headline(results: dict) -> str:
    """One line on the growth fit of the demo's sessions, whichever model was chosen."""
    used, total = results.get("n_sessions") or 0, results.get("n_sessions_total") or 0
    span = f"{used} of {total} sessions in the fit" + (f", over {results['span_days']:.0f} days" if used > 1 else "")
    if results["model"] == "von_bertalanffy":
        return (f"growth, von Bertalanffy ({span}): L_inf {results['L_inf_mm']:.1f} +- {results['L_inf_mm_sd']:.1f} mm, "
                f"k {results['k_per_day']:.4f} +- {results['k_per_day_sd']:.4f} per day (+- one standard error)")
    if results["model"] == "linear":
        return (f"growth, linear ({span}): {results['linear_slope_mm_per_day']:.3f} +- {results['linear_slope_mm_per_day_sd']:.3f} mm per day"
                " (+- one standard error; too short a span or too few fish for a von Bertalanffy curve)")
    reason = "; ".join(results.get("growth_warnings") or []) or "too few measured fish"
    return f"growth ({span}): no curve fitted: {reason}"
