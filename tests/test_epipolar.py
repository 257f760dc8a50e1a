import jax.numpy as jnp
import numpy as np
from hypothesis import example, given

from fishnb.geometry.epipolar import EpipolarCurve, distance_to_curve, epipolar_bends
from fishnb.synth.keypoints import random_fish_in_view
from tests.geometry_cases import RIG_CASES, rig_from_seed, rig_of_family


CHORD_PX = 0.12  # the polyline's chords stay within about 0.1 px of the true curve at 512 samples (the worst case found: 0.104 px)


@given(RIG_CASES)
@example(("no_glass", 271589))  # that worst case: a fish near the curve's end, where the samples lie far apart
def test_true_correspondences_lie_on_the_curve(case):
    family, seed = case
    rig = rig_of_family(family, seed)
    points, _ = random_fish_in_view(rig, np.random.default_rng(seed), 20)
    uv_left, uv_right, _, _ = rig.project(points.reshape(-1, 3))
    curve = rig.epipolar_curve(uv_left)
    distance, closest = distance_to_curve(curve, uv_right)
    assert float(distance.max()) < CHORD_PX
    np.testing.assert_allclose(np.asarray(closest), np.asarray(uv_right), atol=CHORD_PX)
    # And the other way round.
    back = rig.epipolar_curve(uv_right, source="right")
    assert float(distance_to_curve(back, uv_left)[0].max()) < CHORD_PX


def test_the_curve_bends_through_glass_and_is_straight_in_air():
    rig = rig_from_seed(11, distortion=False)  # lens distortion would bend even the in-air line
    for glass, bends in ((rig, True), (rig.in_air(), False)):
        drawn = epipolar_bends(glass, [[300.0, 250.0]], depth_range_mm=(20.0, 1000.0))
        assert drawn.size_px == tuple(glass.right.size) and len(drawn.points_px[0]) >= 2
        assert (drawn.sagitta_px[0] > 1.0) == bends, drawn.sagitta_px


def test_distance_table_broadcasts_curves_against_pixels():
    rig = rig_from_seed(2)
    points, _ = random_fish_in_view(rig, np.random.default_rng(2), 4)
    uv_left, uv_right, _, _ = rig.project(points[:, 0])
    curve = rig.epipolar_curve(uv_left)
    table = EpipolarCurve(curve.points_px[:, None], curve.valid[:, None], curve.depth_mm)
    distance, closest = distance_to_curve(table, uv_right)
    assert distance.shape == (4, 4) and closest.shape == (4, 4, 2)
    np.testing.assert_allclose(np.diag(np.asarray(distance)), np.asarray(distance_to_curve(curve, uv_right)[0]))
    # Brute force over densely resampled segments (spacing < 0.02 px).
    dense = np.asarray(curve.points_px)
    for i in range(4):
        steps = np.linspace(0.0, 1.0, 2000)[:, None, None]
        fine = (dense[i, :-1] + steps * (dense[i, 1:] - dense[i, :-1])).reshape(-1, 2)
        for j in range(4):
            brute = np.min(np.linalg.norm(fine - np.asarray(uv_right[j]), axis=1))
            assert abs(brute - float(distance[i, j])) < 0.01


def test_a_curve_without_valid_segments_is_infinitely_far():
    curve = EpipolarCurve(jnp.zeros((1, 3, 2)), jnp.array([[True, False, True]]), jnp.array([1.0, 2.0, 3.0]))
    distance, closest = distance_to_curve(curve, jnp.array([[1.0, 1.0]]))
    assert np.isinf(float(distance[0])) and np.isnan(np.asarray(closest)).all()
