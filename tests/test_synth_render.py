"""The synthetic aquarium's parts: fish model, visibility rules, rendering through the glass, camera noise."""

import numpy as np
import pytest

from fishnb.keypoints import KEYPOINTS
from fishnb.synth import fish as fish_model
from fishnb.synth import render, sensor, sprites, swim, truth
from fishnb.synth.batch import backproject_rays, project_both
from fishnb.synth.keypoints import fish_keypoints
from fishnb.synth.population import GrowthModel, draw_population, von_bertalanffy
from fishnb.synth.rig import paper_rig, scaled_rig
from fishnb.synth.tank import random_tank
from fishnb.synth.textures import TextureBank

SIZE = (612, 512)


@pytest.fixture(scope="module")
def rig():
    return scaled_rig(paper_rig(), SIZE)


@pytest.fixture(scope="module")
def tank(rig):
    bank = TextureBank(0, texel_mm=0.35 * 4, size=400)
    return random_tank(np.random.default_rng(2), rig, "wBG", bank)


def _pose(mouth, forward, up, length, bend_c=0.0, bend_s=0.0):
    one = lambda v: np.asarray(v, float)[None]
    return fish_model.FishPose(one(mouth), one(forward), one(up), one(length), one(bend_c), one(bend_s), one(0.2), one(1.0))


def test_straight_fish_keypoints_match_the_body_fractions():
    pose = _pose([10, 20, 200], [1, 0, 0], [0, -1, 0], 50)
    np.testing.assert_allclose(fish_model.keypoints(pose)[0], fish_keypoints([10, 20, 200], [1, 0, 0], [0, -1, 0], 50), atol=1e-12)
    assert fish_model.chord_length(pose)[0] == pytest.approx(50)


def test_a_bent_fish_is_shorter_from_mouth_to_tail_than_along_its_body():
    for bend_c, bend_s in ((0.8, 0.0), (0.0, 0.4), (-0.5, 0.3)):
        pose = _pose([0, 0, 200], [1, 0, 0], [0, -1, 0], 60, bend_c, bend_s)
        chord = fish_model.chord_length(pose)[0]
        assert 0.85 * 60 < chord < 60
        points, _ = fish_model.centreline(pose, np.linspace(0, 1, 400))
        arc = np.sum(np.linalg.norm(np.diff(points[0], axis=0), axis=1))
        assert arc == pytest.approx(60, rel=1e-3)


def test_the_eye_keypoint_is_on_the_flank_that_faces_the_viewer():
    pose = _pose([0, 0, 200], [1, 0, 0], [0, -1, 0], 40)
    lateral = fish_model.lateral_axis(pose.forward, pose.up)[0]
    for sign in (+1, -1):
        eye = fish_model.keypoints(pose, viewer=sign * 1000 * lateral)[0, KEYPOINTS.index("eye")]
        assert sign * ((eye - pose.mouth[0]) @ lateral) > 0


@pytest.mark.parametrize(
    "view_dir, hidden",
    [
        ([0, 0, -1], set()),  # side view
        ([-1, 0, 0], {"mouth", "eye"}),  # seen from behind
        ([1, 0, 0], {"caudal_fin"}),  # head-on
        ([0, 1, 0], {"dorsal_fin"}),  # from below (up is -y)
        ([0, -1, 0], {"ventral_fin"}),  # from above
    ],
)
def test_self_occlusion_rules(view_dir, hidden):
    flags = truth.self_hidden(np.asarray(view_dir, float), np.array([1.0, 0, 0]), np.array([0, -1.0, 0]))
    assert {k for k, f in zip(KEYPOINTS, flags) if f} == hidden


def test_plane_coordinates_interpolated_from_the_ray_grid_match_exact_rays(rig, tank):
    """The half-resolution background uses rays interpolated from an 8-px grid; check against exact per-pixel rays."""
    import cv2

    view = render.make_view(rig, "left")
    wall_t, wall_texel, _ = render._plane_hits(tank, view)[0]
    half = (SIZE[0] // 2, SIZE[1] // 2)
    interpolated = cv2.resize(wall_texel.astype(np.float32), half, interpolation=cv2.INTER_LINEAR)
    rng = np.random.default_rng(0)
    x = rng.integers(4, half[0] - 4, 200)
    y = rng.integers(4, half[1] - 4, 200)
    # Half-resolution pixel x is centred on full-resolution u = 2 x + 0.5.
    origin, direction, ok = backproject_rays(view.camera, view.port, np.stack([2 * x + 0.5, 2 * y + 0.5], 1))
    o, d = tank.frame.from_world(origin), direction @ tank.frame.R_world_tank
    t = (tank.back_mm - o[:, 2]) / d[:, 2]
    hit = o + t[:, None] * d
    exact = (hit[:, :2] - tank.texture_offset_mm[0]) @ tank.texture_axes[0].T / tank.texel_mm
    error_mm = np.linalg.norm(interpolated[y, x] - exact, axis=1) * tank.texel_mm
    assert ok.all() and error_mm.max() < 0.05 * tank.texel_mm + 0.02


def _lone_fish_image(rig, tank, pose, velocity=(0.0, 0.0, 0.0)):
    """Render one fish on a flat grey background with no props; returns the image, its layer and keypoint pixels."""
    view = render.make_view(rig, "left")
    w, h = view.size
    look = fish_model.random_look(np.random.default_rng(1), pose.length_mm)
    look = look._replace(caudal_alpha=np.array([0.5]), body_alpha=np.array([1.0]))
    frame = sprites.FishFrame(pose, look, np.asarray(velocity, float)[None])
    tank = tank._replace(optics=tank.optics._replace(focus_depth_mm=float(tank.frame.from_world(pose.mouth)[0, 2]), exposure_ms=10.0))
    mesh, kp, kp_end = sprites.fish_points(frame, view.centre_world, tank.optics.exposure_ms / 1000)
    points = np.concatenate([mesh.vertices[0], kp[0], kp_end[0]])
    uv, _, ok, _ = project_both(rig, points)
    nv = mesh.vertices.shape[1]
    static = render.Static(np.full((h, w, 3), 128, np.uint8), np.full((h, w), np.inf, np.float32), np.full((h, w), np.inf, np.float32), None, None, 0.0)
    image = static.image.copy()
    ids = np.full((h, w), -1, np.int16)
    water = backproject_rays(view.camera, view.port, uv[:nv].mean(axis=0, keepdims=True))[1]
    layers = sprites.render_fish(image, static, ids, view, tank, frame, mesh, uv[None, :nv], ok[None, :nv], uv[None, nv : nv + 5], uv[None, nv + 5 :], water)
    return image, layers[0], uv[nv : nv + 5], ids


def test_a_rendered_fish_covers_its_keypoints(rig, tank):
    centre = tank.frame.to_world([0.0, 0.0, 150.0])
    pose = _pose(centre + [25, 0, 0], tank.frame.right, -tank.frame.down, 50)
    image, layer, uv, ids = _lone_fish_image(rig, tank, pose)
    sil = layer.silhouette
    def at(name, reach=0):
        u, v = np.round(uv[KEYPOINTS.index(name)]).astype(int) - [layer.x0, layer.y0]
        return sil[v - reach : v + reach + 1, u - reach : u + reach + 1].max()

    assert at("eye") > 0.95
    assert at("dorsal_fin") > 0.2
    assert at("ventral_fin") > 0.5
    assert at("mouth", reach=1) > 0.3  # the pointed tip: the outline passes through it
    assert 0.1 < at("caudal_fin", reach=1) < 0.8  # the edge of a partly transparent fin
    eye = image[int(round(uv[1, 1])), int(round(uv[1, 0]))].mean()
    assert eye < 0.6 * 128  # the pupil is dark against the mid-grey background (through some haze)
    assert (ids >= 0).sum() == pytest.approx((sil > 0.5).sum(), rel=0.05)
    # The silhouette spans the keypoints' extent along the body.
    ys, xs = np.nonzero(sil > 0.1)
    assert xs.min() + layer.x0 <= uv[:, 0].min() + 1 and xs.max() + layer.x0 >= uv[:, 0].max() - 1


def test_motion_blur_length_is_speed_times_exposure_in_pixels(rig, tank):
    centre = tank.frame.to_world([0.0, 0.0, 150.0])
    pose = _pose(centre, tank.frame.right, -tank.frame.down, 40)
    speed = 200.0  # mm/s along the body, 10 ms exposure: 2 mm
    _, layer, uv, _ = _lone_fish_image(rig, tank, pose, velocity=speed * tank.frame.right)
    px_per_mm = np.linalg.norm(uv[0] - uv[-1]) / 40
    assert layer.blur_px == pytest.approx(2.0 * px_per_mm, rel=0.05)
    assert abs(layer.blur_dir @ (uv[0] - uv[-1]) / np.linalg.norm(uv[0] - uv[-1])) > 0.99


def test_defocus_vanishes_at_the_focus_and_grows_away_from_it(rig, tank):
    view = render.make_view(rig, "left")
    optics = tank.optics._replace(focus_depth_mm=200.0, f_number=8.0)
    sigma = render.defocus_sigma_px(view, np.array([50.0, 150.0, 200.0, 300.0, 400.0]), optics)
    assert sigma[2] == pytest.approx(0.0, abs=1e-9)
    assert sigma[0] > sigma[1] > 0 and sigma[4] > sigma[3] > 0


def test_sensor_noise_has_the_signal_dependent_sd(rig, tank):
    view = render.make_view(rig, "left")
    optics = tank.optics._replace(psf_sigma_px=0.0, noise_gain=0.2, noise_floor=4.0)
    noise = sensor.NoiseBank(3, view.size)
    for level in (40, 160):
        flat = np.full((view.size[1], view.size[0], 3), level, np.uint8)
        out = sensor.finish(flat, view, optics, np.random.default_rng(level), noise).astype(float)
        assert out.mean() == pytest.approx(level, abs=0.5)
        assert out.std() == pytest.approx(np.sqrt(0.2 * level + 4.0), rel=0.1)


def test_swimmers_stay_in_the_water_and_move_smoothly(rig, tank):
    view = render.make_view(rig, "left")
    rng = np.random.default_rng(4)
    lengths = rng.uniform(15, 80, 30)
    state = swim.place(rng, tank, [view], np.arange(30), lengths, np.ones(30))
    assert len(state.fish) >= 20
    for _ in range(40):
        before = state.centre
        state = swim.step(rng, state, tank, 0.25)
        assert np.all(np.linalg.norm(state.centre - before, axis=1) <= 6 * state.length_mm * 0.25 + 1e-9)
        body = swim._body_points(state.centre, state.forward(), state.length_mm)
        assert swim._inside(tank, body, margin=0.0).mean() > 0.97


def test_population_follows_von_bertalanffy_within_limits():
    days = np.array([0.0, 30.0, 60.0, 120.0])
    table = draw_population(np.random.default_rng(0), 300, GrowthModel(), days)
    lengths = von_bertalanffy(days[None], table.L_inf_mm.to_numpy()[:, None], table.k_per_day.to_numpy()[:, None], table.t0_day.to_numpy()[:, None])
    assert lengths.min() >= 15 and lengths.max() <= 80
    assert np.all(np.diff(lengths, axis=1) > 0)
    assert np.median(table.k_per_day) == pytest.approx(GrowthModel().k_per_day, rel=0.1)
    assert von_bertalanffy(10.0, 70.0, 0.02, 10.0) == 0.0


def test_the_plain_scene_is_flat_sharp_and_noiseless(rig):
    """Scene ``plain``: no props, flat walls, no surface, haze, caustics or vignetting, no blur of any kind, no sensor noise."""
    bank = TextureBank(0, texel_mm=0.35 * 4, size=400)
    tank = random_tank(np.random.default_rng(2), rig, "plain", bank)
    assert tank.props.count == 0 and tank.lighting.haze_per_mm == 0 and tank.lighting.caustics == 0
    view = render.make_view(rig, "left")
    assert np.all(render.defocus_sigma_px(view, np.array([40.0, 200.0, 450.0]), tank.optics) == 0)
    assert tank.optics.exposure_ms == 0  # fish do not move during the exposure: no motion blur
    static = render.render_static(tank, view, np.zeros((0, 2)), np.zeros(0, bool), np.random.default_rng(0))
    _, counts = np.unique(static.image.reshape(-1, 3), axis=0, return_counts=True)
    assert np.sort(counts)[-2:].sum() > 0.97 * counts.sum()  # back wall and floor, one colour each (but where they meet)
    finished = sensor.finish(static.image, view, tank.optics, np.random.default_rng(0), sensor.NoiseBank(3, view.size))
    assert np.array_equal(finished, static.image)


@pytest.mark.parametrize("shapes", [((3,), (3,)), ((40, 3), (40, 3)), ((6, 5, 3), (3,)), ((3,), (7, 3)), ((4, 1, 3), (1, 6, 3))])
def test_the_renderers_cross_product_is_numpys_bit_for_bit(shapes, rng):
    """So that replacing np.cross keeps every rendered image of a seed as it was."""
    from fishnb.synth.vectors import cross

    a, b = rng.normal(size=shapes[0]) * 300.0, rng.normal(size=shapes[1])
    np.testing.assert_array_equal(cross(a, b), np.cross(a, b))
    single = a.astype(np.float32)
    assert cross(single, single * 2).dtype == np.float32
