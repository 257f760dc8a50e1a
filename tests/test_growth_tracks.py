"""Track linking, track lengths and session summaries against constructed truth."""

import numpy as np
import pandas as pd
import pytest

from fishnb.growth import (
    MeasurementSimulation, SessionOptions, TrackOptions, check_measurements, length_kde, link_tracks, place_in_time,
    simulate_sessions, summarise_lengths, summarise_sessions, track_lengths,
)
from fishnb.growth.sessions import trimmed_mean
from fishnb.growth.tracks import link_clip


def _walk(start_mm, heading, frames, step_mm=3.0):
    heading = np.asarray(heading, float) / np.linalg.norm(heading)
    return np.asarray(start_mm, float) + np.arange(frames)[:, None] * step_mm * heading, np.tile(heading, (frames, 1))


def test_two_fish_two_tracks_and_a_missed_frame_is_bridged():
    a_centre, a_dir = _walk([0, 0, 300], [1, 0, 0], 6)
    b_centre, b_dir = _walk([0, 40, 300], [-1, 0, 0.2], 6)
    keep_a = np.array([0, 1, 3, 4, 5])  # fish a missed in frame 2 (gap of 1)
    frames = np.concatenate([keep_a, np.arange(6)])
    centre = np.concatenate([a_centre[keep_a], b_centre])
    direction = np.concatenate([a_dir[keep_a], b_dir])
    track = link_clip(frames, centre, direction, TrackOptions())
    assert len(set(track[:5])) == 1 and len(set(track[5:])) == 1 and track[0] != track[5]


@pytest.mark.parametrize("breaker", ["gap", "jump", "turn"])
def test_links_break_beyond_the_limits(breaker):
    centre, direction = _walk([0, 0, 300], [1, 0, 0], 6)
    frames = np.arange(6)
    if breaker == "gap":
        frames = np.array([0, 1, 2, 6, 7, 8])  # 3 frames missed > max_gap_frames = 2
    elif breaker == "jump":
        centre[3:] += [0, 60.0, 0]  # 60 mm in one frame > 40 mm
    else:
        direction[3:] = [-1, 0, 0]  # the tail-mouth axis flips
    track = link_clip(frames, centre, direction, TrackOptions())
    assert len(set(track[:3])) == 1 and len(set(track[3:])) == 1 and track[0] != track[3]


def _sim(seed=3, **simulation):
    table, population = simulate_sessions(sessions=2, fish=60, seed=seed, simulation=MeasurementSimulation(**simulation))
    return place_in_time(check_measurements(table, "simulated")), population


def test_simulated_tracks_are_pure_and_little_fragmented():
    table, _ = _sim()
    measured = table[table["measured"]]
    tracks = track_lengths(link_tracks(measured, TrackOptions()))
    assert (tracks["purity"] * tracks["n_measurements"]).sum() / len(measured) > 0.95
    true_tracks = measured.groupby(["session", "clip"])["true_fish"].nunique().sum()
    assert true_tracks <= len(tracks) <= 1.4 * true_tracks  # breaks: fish turning at the tank walls, missed frames


def test_linking_off_gives_one_track_per_measurement():
    table, _ = _sim()
    measured = table[table["measured"]]
    tracks = track_lengths(link_tracks(measured, TrackOptions(link=False)))
    assert len(tracks) == len(measured) and (tracks["n_measurements"] == 1).all()


def test_track_length_is_the_median_and_shrugs_off_an_outlier():
    table, _ = _sim(outlier_rate=0.0, miss_rate=0.0, length_sd_mm=0.5)
    measured = table[table["measured"]]
    tracks = track_lengths(link_tracks(measured, TrackOptions()))
    long = tracks[(tracks["n_measurements"] >= 5) & (tracks["purity"] == 1.0)]
    truth = measured.groupby(["session", "true_fish"])["true_length_mm"].first()
    error = long["length_mm"].to_numpy() - truth.loc[list(zip(long["session"], long["true_fish"]))].to_numpy()
    assert np.median(np.abs(error)) < 0.6
    one = measured[measured["true_fish"] == long["true_fish"].iloc[0]].copy()
    one = one[one["session"] == long["session"].iloc[0]]
    one.loc[one.index[0], "length_mm"] *= 1.4
    plain = one.drop(columns="length_sd_mm")  # without measurement errors: the plain median
    assert track_lengths(link_tracks(plain))["length_mm"].iloc[0] == pytest.approx(np.median(one["length_mm"]))


def test_given_track_column_and_fish_ids_are_respected():
    table = pd.DataFrame({"session": ["2025-01-01"] * 5, "length_mm": [50, 52, 51, 40, 41], "fish": ["a", "a", "a", "b", "b"]})
    table = place_in_time(check_measurements(table, "minimal"))
    tracks = track_lengths(link_tracks(table))
    assert sorted(tracks["length_mm"]) == [40.5, 51.0] and sorted(tracks["n_measurements"]) == [2, 3]
    by_track = table.assign(track=["x", "y", "y", "y", "x"])
    assert sorted(track_lengths(link_tracks(by_track))["n_measurements"]) == [2, 3]
    mad = track_lengths(link_tracks(table)).set_index("track").loc["fish-a", "mad_mm"]
    assert mad == pytest.approx(1.4826 * 1.0)


def test_trimmed_mean_and_session_statistics(rng):
    assert trimmed_mean(np.arange(1.0, 11.0), 0.1) == pytest.approx(5.5)
    x = rng.normal(50.0, 5.0, 400)
    summary, medians = summarise_lengths(x, rng, SessionOptions(n_boot=2000))
    assert summary["median_ci_low_mm"] < 50.0 < summary["median_ci_high_mm"]
    assert summary["median_se_mm"] == pytest.approx(1.2533 * 5.0 / np.sqrt(400), rel=0.2)
    assert summary["iqr_mm"] == pytest.approx(2 * 0.6745 * 5.0, rel=0.15)
    assert medians.shape == (2000,)


def test_kde_integrates_to_one(rng):
    x = rng.normal(40.0, 4.0, 100)
    grid = np.linspace(0, 80, 2001)
    assert np.trapezoid(length_kde(x, grid), grid) == pytest.approx(1.0, abs=1e-3)


def test_sessions_are_reproducible_and_independent_of_other_sessions():
    table, _ = _sim()
    tracks = track_lengths(link_tracks(table[table["measured"]]))
    both = summarise_sessions(tracks, SessionOptions(n_boot=200, seed=5))
    first = summarise_sessions(tracks[tracks["day"] == 0], SessionOptions(n_boot=200, seed=5))
    np.testing.assert_array_equal(both.boot_median_mm[0], first.boot_median_mm[0])
    assert list(both.table["day"]) == [0.0, 14.0] and both.table["in_fit"].all()


def test_tables_of_several_files_never_share_a_track():
    """Two tanks pooled in one group reuse pair names and fish ids; their tracks stay apart."""
    table, _ = simulate_sessions(sessions=1, fish=30, seed=5)
    both = pd.concat([check_measurements(table, "tankA.csv"), check_measurements(table, "tankB.csv")], ignore_index=True)
    tracks = track_lengths(link_tracks(place_in_time(both)[lambda t: t["measured"]]))
    single = track_lengths(link_tracks(place_in_time(check_measurements(table, "tankA.csv"))[lambda t: t["measured"]]))
    assert len(tracks) == 2 * len(single)
    unlinked = track_lengths(link_tracks(place_in_time(both)[lambda t: t["measured"]], TrackOptions(link=False)))
    assert unlinked["n_measurements"].max() == 1


def test_weighted_median_reduces_to_the_median_and_follows_the_weights():
    from fishnb.growth.tracks import weighted_median

    for values in ([40.0, 41.0], [50.0, 52.0, 51.0], [1.0, 5.0, 2.0, 9.0]):
        assert weighted_median(np.array(values), np.ones(len(values))) == pytest.approx(np.median(values))
    assert weighted_median(np.array([40.0, 50.0, 60.0]), np.array([1.0, 1.0, 10.0])) == 60.0


def test_track_error_is_the_precision_weighted_median_error():
    table = pd.DataFrame({"session": ["2025-01-01"] * 4, "length_mm": [50.0, 51.0, 52.0, 60.0], "length_sd_mm": [1.0, 1.0, 2.0, 2.0],
                          "fish": ["a", "a", "a", "b"]})
    tracks = track_lengths(link_tracks(place_in_time(check_measurements(table, "t.csv")))).set_index("track")
    assert tracks.loc["fish-b", "length_sd_mm"] == 2.0  # one measurement: its own error
    assert tracks.loc["fish-a", "length_sd_mm"] == pytest.approx(np.sqrt(np.pi / 2 / (1 + 1 + 0.25)))
    assert tracks.loc["fish-a", "length_mm"] == 51.0


def test_session_spread_splits_into_measurement_error_and_fish():
    """Simulated sessions with known errors: the real size variation between fish is recovered."""
    table, population = _sim(outlier_rate=0.0, length_sd_mm=3.0)
    tracks = track_lengths(link_tracks(table[table["measured"]], TrackOptions(link=False)))
    sessions = summarise_sessions(tracks, SessionOptions(n_boot=50)).table
    for row in sessions.itertuples():
        seen = tracks[tracks["session"] == row.session]
        true_sd = seen["true_fish"].map(population[population["session"] == row.session].set_index("fish")["length_mm"]).std()
        assert row.between_fish_sd_mm == pytest.approx(true_sd, rel=0.15)
        assert 0.05 < row.measurement_share < 0.6
        assert abs(row.weighted_mean_mm - row.mean_mm) < 3 * row.weighted_mean_se_mm
