"""The shared definitions: fish length, body-axis angle, quality names, jit shape buckets."""

import numpy as np

from fishnb.keypoints import CAUDAL, MOUTH, QUALITY_UNKNOWN, axis_angle_deg, fish_length, quality_names
from fishnb.padding import pad_rows, padded_multiple, padded_size


def test_fish_length_is_mouth_to_caudal_fin_over_any_batch():
    points = np.random.default_rng(0).normal(size=(2, 3, 5, 3))
    np.testing.assert_allclose(fish_length(points), np.linalg.norm(points[..., MOUTH, :] - points[..., CAUDAL, :], axis=-1))
    assert fish_length(points[0, 0]).shape == ()


def test_axis_angle_ignores_the_sense_and_is_nan_without_a_body():
    axis = np.array([0.0, 0.0, 1.0])
    body = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -2.0], [1.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    angle = axis_angle_deg(body, axis)
    np.testing.assert_allclose(angle[:3], [90.0, 0.0, 45.0], atol=1e-12)
    assert np.isnan(angle[3])
    np.testing.assert_array_equal(axis_angle_deg(-body[:3], axis), angle[:3])


def test_quality_names_take_the_most_probable_class_or_say_unknown():
    assert list(quality_names(np.array([[0.1, 0.2, 0.7], [0.6, 0.3, 0.1]]))) == ["high", "low"]
    assert list(quality_names(np.zeros((2, 0)))) == [QUALITY_UNKNOWN] * 2
    assert len(quality_names(np.zeros((0, 3)))) == 0


def test_shape_buckets_are_powers_of_the_growth_factor_above_the_minimum():
    assert [padded_size(n, 16) for n in (0, 1, 16, 17, 100)] == [16, 16, 16, 32, 128]
    assert [padded_size(n, 256, growth=4) for n in (1, 256, 257, 5000)] == [256, 256, 1024, 16384]
    padded = pad_rows(np.ones((3, 2)), 8, fill=-1.0)
    assert padded.shape == (8, 2) and (padded[:3] == 1).all() and (padded[3:] == -1).all()


def test_chunk_buckets_are_whole_chunks_at_least_one():
    assert [padded_multiple(n, 8) for n in (0, 1, 8, 9, 17)] == [8, 8, 8, 16, 24]
