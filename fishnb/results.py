"""Result folders on disk, at the edge beside the CLI: tables, figures and reports of an ablation or a growth analysis.

The stages compute (:mod:`fishnb.evaluate`, :mod:`fishnb.growth`), the
figures draw what they are given (:mod:`fishnb.plotting`); this module is
the one place that puts both into files, each written atomically
(:mod:`fishnb.output`).
"""

from pathlib import Path

import matplotlib.pyplot as plt
import pandas as pd

from fishnb import plotting
from fishnb.detect.compare import QualityConfusion
from fishnb.evaluate import ABLATION_COLUMNS
from fishnb.growth.curves import growth_curves, length_distributions, parameter_cloud
from fishnb.growth.report import OUTPUT_FILES, growth_fit_dict, report_markdown, sessions_table
from fishnb.output import save_figure, write_json, write_table, write_text

# The first cell of quality_confusion.csv (each column sums to 1) and quality_confusion_counts.csv (fish):
# rows are the labelled quality, columns the predicted one.
CONFUSION_AXES = "ground truth \\ predicted"

__all__ = ["write_ablation", "write_growth_outputs"]


def write_ablation(folder: Path, ablation: pd.DataFrame, measurements: pd.DataFrame, confusions: list[tuple[str, QualityConfusion]]) -> None:
    """``ablation.csv``, ``measurements.csv``, the two paper-style table figures and, of the ``(scene, confusion)``
    pairs, ``quality_confusion.csv`` (normalised per predicted class, the paper's Table 1) and
    ``quality_confusion_counts.csv`` (the fish those rates are over), one block of rows per pair."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    write_table(ablation, folder / "ablation.csv", columns=[c for c in ABLATION_COLUMNS if c in ablation])
    write_table(measurements, folder / "measurements.csv")
    for name, table in (("quality_confusion", "per_predicted"), ("quality_confusion_counts", "counts")):
        rows = pd.concat([getattr(confusion, table).assign(scene=scene) for scene, confusion in confusions])
        write_table(rows, folder / f"{name}.csv", index=True, index_label=CONFUSION_AXES)
    for value, name in (("bad_match_pct", "bad_matches"), ("rmse_mm", "rmse")):
        save_figure(plotting.plot_ablation_table(ablation, value), folder / f"ablation_{name}.png", bbox_inches="tight")


def write_growth_outputs(analysis, out: str | Path) -> dict:
    """Write :data:`fishnb.growth.report.OUTPUT_FILES` into ``out`` (each atomically; ``parameters.png`` with a bootstrap only);
    returns ``{name: path}``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    fit, sessions, tracks, curve, distributions, parameters, report = OUTPUT_FILES
    paths = {name: out / name for name in (fit, sessions, tracks)}
    write_json(paths[fit], growth_fit_dict(analysis), indent=1)
    write_table(sessions_table(analysis), paths[sessions])
    write_table(analysis.tracks, paths[tracks])
    figures = {
        "Growth curve": (curve, plotting.plot_growth(analysis, growth_curves(analysis))),
        "Length distributions per session": (distributions, plotting.plot_session_distributions(length_distributions(analysis))),
    }
    if analysis.overall.von_bertalanffy is not None and analysis.overall.von_bertalanffy.bootstrap is not None:
        figures["L_inf and k: how well they are separated"] = (parameters, plotting.plot_growth_parameters(parameter_cloud(analysis.overall.von_bertalanffy)))
    for title, (name, figure) in figures.items():
        paths[name] = save_figure(figure, out / name, dpi=110)
        plt.close(figure)
    paths[report] = write_text(out / report, report_markdown(analysis, {title: name for title, (name, _) in figures.items()}))
    return paths
