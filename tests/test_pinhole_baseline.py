import numpy as np

from fishnb.geometry.pinhole import fit_underwater_pinhole, working_volume_points
from fishnb.geometry.camera import project_in_air
from fishnb.rig import StereoRig
from fishnb.synth.keypoints import random_fish_in_view
from tests.geometry_cases import rig_from_seed


def test_underwater_pinhole_beats_the_in_air_model_but_is_not_exact():
    rig = rig_from_seed(4)
    camera, port = rig.view("left")
    fit = fit_underwater_pinhole(camera, port)
    assert fit.converged and 0 < int(fit.steps) < 200
    fitted = fit.camera
    p_world, uv, valid = working_volume_points(camera, port)
    p_world, uv = p_world[valid], uv[valid]
    error_fitted = np.linalg.norm(np.asarray(project_in_air(fitted, p_world)[0]) - np.asarray(uv), axis=-1)
    error_air = np.linalg.norm(np.asarray(project_in_air(camera, p_world)[0]) - np.asarray(uv), axis=-1)
    # The fitted focal length absorbs most of the water's magnification ...
    assert 1.2 < float(fitted.K[0, 0] / camera.K[0, 0]) < 1.45
    assert np.median(error_fitted) < 0.05 * np.median(error_air)
    # ... but a flat port is no pinhole: a residual remains.
    assert error_fitted.max() > 0.05


def test_lengths_with_pinhole_baselines_are_biased():
    rig = rig_from_seed(8)
    points, lengths = random_fish_in_view(rig, np.random.default_rng(0), 30)
    uv_left, uv_right, _, _ = rig.project(points)
    underwater = StereoRig(
        fit_underwater_pinhole(rig.left, rig.port_left).camera, fit_underwater_pinhole(rig.right, rig.port_right).camera, None, None
    )
    errors = {}
    for name, model in (("exact", rig), ("in_air", rig.in_air()), ("underwater", underwater)):
        p = np.asarray(model.triangulate(uv_left, uv_right).p_world)
        errors[name] = np.abs(np.linalg.norm(p[:, 0] - p[:, 4], axis=-1) - lengths)
    assert errors["exact"].max() < 1e-6
    assert np.median(errors["in_air"]) > 10 * np.median(errors["underwater"])
    assert np.median(errors["underwater"]) > 1e-3
