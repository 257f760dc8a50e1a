"""Reading measurement tables: bad input names file, line and column; groups, clips and filters."""

import numpy as np
import pandas as pd
import pytest

from fishnb.errors import FishnbInputError
from fishnb.growth import MeasurementFilters, apply_filters, read_measurements


def _write(path, text):
    path.write_text(text)
    return path


MINIMAL = "session,length_mm\n2025-03-03,40.5\n2025-03-03,42\n2025-03-17,44.0\n"


def test_minimal_table_reads_with_days_since_first_session(tmp_path):
    table = read_measurements(_write(tmp_path / "m.csv", MINIMAL))
    assert list(table["day"]) == [0.0, 0.0, 14.0] and table["measured"].all()
    assert list(table["line"]) == [2, 3, 4] and set(table["group"]) == {"all"}


@pytest.mark.parametrize("text, expected", [
    ("session,length\n2025-03-03,40\n", "missing column(s) length_mm"),
    ("session,length_mm\n03/03/2025,40\n", "line 2, column session: '03/03/2025' is not an ISO date"),
    ("session,length_mm\n2025-03-03,40\n2025-03-03,forty\n", "line 3, column length_mm: 'forty' is not a number"),
    ("session,length_mm,frame\n2025-03-03,40,1.5\n", "line 2, column frame"),
    ("session,length_mm,status\n2025-03-03,,dropped\n2025-03-04,40,dropped\n", "no measured rows"),
    ("", "the file is empty"),
])
def test_bad_input_names_file_line_and_column(tmp_path, text, expected):
    path = _write(tmp_path / "bad.csv", text)
    with pytest.raises(FishnbInputError) as err:
        read_measurements([path])
    assert expected in str(err.value) and "bad.csv" in str(err.value)


def test_missing_file_and_missing_group_column(tmp_path):
    with pytest.raises(FishnbInputError, match="no such measurement table"):
        read_measurements([tmp_path / "nope.csv"])
    path = _write(tmp_path / "m.csv", MINIMAL)
    with pytest.raises(FishnbInputError, match="no column 'tank' for --group"):
        read_measurements([path], group="tank")


def test_groups_from_a_column_or_one_per_file(tmp_path):
    a = _write(tmp_path / "tankA.csv", MINIMAL)
    b = _write(tmp_path / "tankB.csv", MINIMAL.replace("2025-03-03", "2025-03-01"))
    table = read_measurements([a, b], group="file")
    assert list(dict.fromkeys(table["group"])) == ["tankA", "tankB"]
    assert table["day"].min() == 0.0 and table.loc[table["group"] == "tankA", "day"].min() == 2.0  # one time origin
    tagged = _write(tmp_path / "t.csv", "session,length_mm,tank\n2025-03-03,40,x\n2025-03-03,41,y\n")
    assert list(read_measurements([tagged], group="tank")["group"]) == ["x", "y"]


def test_parquet_reads_like_csv(tmp_path):
    pytest.importorskip("pyarrow")
    frame = pd.DataFrame({"session": ["2025-03-03", "2025-03-10"], "length_mm": [40.0, np.nan], "status": ["measured", "dropped"]})
    frame.to_parquet(tmp_path / "m.parquet")
    table = read_measurements([tmp_path / "m.parquet"])
    assert list(table["measured"]) == [True, False]


def test_clips_are_derived_where_frame_numbers_restart(tmp_path):
    rows = ["pair,session,frame,length_mm"]
    for clip in range(2):
        for frame in range(3):
            rows += [f"s00_c{clip}_f{frame},2025-03-03,{frame},40", f"s00_c{clip}_f{frame},2025-03-03,{frame},41"]
    table = read_measurements(_write(tmp_path / "m.csv", "\n".join(rows) + "\n"))
    assert list(table["clip"]) == ["0"] * 6 + ["1"] * 6


def test_filters_drop_what_the_paper_drops_and_count_it(tmp_path):
    text = (
        "session,length_mm,quality_left,quality_right,box_aspect_left,box_aspect_right,direction_angle_deg\n"
        "2025-03-03,40,high,high,2.0,2.0,60\n"      # kept
        "2025-03-03,40,high,medium,2.0,2.0,60\n"    # quality
        "2025-03-03,40,high,high,1.2,2.0,60\n"      # aspect
        "2025-03-03,40,high,high,2.0,2.0,30\n"      # direction
        "2025-03-03,40,,,,,\n"                      # nothing to judge by: kept
    )
    table = read_measurements(_write(tmp_path / "m.csv", text))
    kept, removed = apply_filters(table, MeasurementFilters())
    assert list(kept["line"]) == [2, 6] and removed == {"quality": 1, "box_aspect": 1, "direction": 1}
    loose, _ = apply_filters(table, MeasurementFilters(min_quality="medium", min_box_aspect=None, min_direction_angle_deg=None))
    assert len(loose) == 5
    with pytest.raises(FishnbInputError, match="minimum quality"):
        apply_filters(table, MeasurementFilters(min_quality="best"))


def test_one_instant_written_in_two_time_zones_is_one_session(tmp_path):
    text = "session,length_mm\n2025-03-03T10:00:00+01:00,40\n2025-03-03T09:00:00Z,41\n2025-03-17T10:00:00+01:00,44\n"
    table = read_measurements(_write(tmp_path / "tz.csv", text))
    assert table["session"].nunique() == 2 and list(table["day"]) == [0.0, 0.0, 14.0]


def test_a_table_given_twice_is_refused(tmp_path):
    path = _write(tmp_path / "m.csv", MINIMAL)
    with pytest.raises(FishnbInputError, match="given twice"):
        read_measurements([path, _write(tmp_path / "copy.csv", MINIMAL)])


def test_a_session_the_filters_empty_is_named_not_dropped_without_a_word(tmp_path):
    from fishnb.growth import GrowthOptions, SessionOptions, analyse_growth, growth_fit_dict, summary_lines

    rows = ["session,length_mm,quality_left,quality_right"]
    rows += [f"2025-03-{day:02d},{40 + day + k / 10},high,high" for day in (3, 10, 17) for k in range(6)]
    rows += [f"2025-03-24,{60 + k / 10},low,high" for k in range(4)]  # every row of this session fails [Qu]
    table = read_measurements(_write(tmp_path / "m.csv", "\n".join(rows) + "\n"))
    analysis = analyse_growth(table, GrowthOptions(sessions=SessionOptions(n_boot=50), fit_bootstrap=0))
    assert analysis.filtered_sessions == {"2025-03-24": 4} and growth_fit_dict(analysis)["filtered_sessions"] == {"2025-03-24": 4}
    lines = summary_lines(analysis)
    assert "session 2025-03-24: the filters removed all 4 measured rows: no tracks, left out" in lines
    assert "3 sessions with tracks, 3 fitted (median length, 95 % bootstrap interval, IQR):" in lines


def test_the_report_says_the_interval_level_the_analysis_used(tmp_path):
    from fishnb.growth import GrowthOptions, SessionOptions, analyse_growth
    from fishnb.growth.report import report_markdown

    rows = ["session,length_mm,quality_left,quality_right"] + [f"2025-03-{day:02d},{40 + day + k / 10},high,high" for day in (3, 10, 17) for k in range(6)]
    table = read_measurements(_write(tmp_path / "m.csv", "\n".join(rows) + "\n"))
    report = report_markdown(analyse_growth(table, GrowthOptions(sessions=SessionOptions(n_boot=50, ci=0.9), fit_bootstrap=0)), {})
    assert "the intervals of the session medians are 90 % bootstrap intervals" in report
    assert "(median length, 90 % bootstrap interval, IQR)" in report and "95 % bootstrap" not in report
