"""One stereo pair: the clip's static scene plus the fish of one frame, rendered in both cameras with truth."""

from typing import NamedTuple

import numpy as np

from fishnb.rig import StereoRig
from fishnb.synth import render, sensor, sprites, swim, truth
from fishnb.synth.batch import backproject_rays, project_both
from fishnb.synth.fish import FishLook
from fishnb.synth.tank import Tank, random_tank
from fishnb.synth.textures import TextureBank

SIDES = ("left", "right")


class Clip(NamedTuple):
    """The static part of a clip: rig, per-camera views, tank and rendered static scenes."""

    rig: StereoRig
    views: dict
    tank: Tank
    statics: dict


def make_clip(rng: np.random.Generator, rig: StereoRig, views: dict, scene: str, bank: TextureBank) -> Clip:
    tank = random_tank(rng, rig, scene, bank)
    uv_l, uv_r, ok_l, ok_r = project_both(rig, tank.frame.to_world(tank.props.vertices)) if tank.props.count else (np.zeros((0, 2)),) * 2 + (np.zeros(0, bool),) * 2
    statics = {
        "left": render.render_static(tank, views["left"], uv_l, ok_l, rng),
        "right": render.render_static(tank, views["right"], uv_r, ok_r, rng),
    }
    return Clip(rig, views, tank, statics)


class PairResult(NamedTuple):
    images: dict  # side -> (H, W, 3) uint8 RGB
    truth: dict  # side -> list[FishTruth], one per swimmer
    keypoints: np.ndarray  # (n, 5, 3) world
    pose: object  # FishPose of the swimmers
    velocity: np.ndarray  # (n, 3) mm/s


def render_pair(clip: Clip, swimmers: swim.Swimmers, look: FishLook, rng: np.random.Generator, noise: sensor.NoiseBank) -> PairResult:
    """Render the swimmers (with their looks) into both images of the clip, and measure the truth."""
    tank, rig = clip.tank, clip.rig
    pose = swim.pose(swimmers, tank)
    frame = sprites.FishFrame(pose, look, swim.velocity(swimmers, tank))
    viewer = 0.5 * (clip.views["left"].centre_world + clip.views["right"].centre_world)
    mesh, kp, kp_end = sprites.fish_points(frame, viewer, tank.optics.exposure_ms / 1000.0)
    n, n_vertices = mesh.vertices.shape[:2]
    centres = mesh.vertices.mean(axis=1)
    points = np.concatenate([mesh.vertices.reshape(-1, 3), kp.reshape(-1, 3), kp_end.reshape(-1, 3), centres])
    uv_left, uv_right, ok_left, ok_right = project_both(rig, points)
    cuts = np.cumsum([n * n_vertices, n * 5, n * 5])
    kp_depth = tank.frame.from_world(kp)[..., 2]
    images, truths = {}, {}
    for side, uv_all, ok_all in zip(SIDES, (uv_left, uv_right), (ok_left, ok_right)):
        view = clip.views[side]
        uv_mesh, uv_kp, uv_end, uv_centre = np.split(uv_all, cuts)
        ok_mesh = ok_all[: n * n_vertices].reshape(n, n_vertices)
        water = backproject_rays(view.camera, view.port, uv_centre)[1]
        image = clip.statics[side].image.copy()
        fish_ids = np.full(image.shape[:2], -1, np.int16)
        layers = sprites.render_fish(
            image, clip.statics[side], fish_ids, view, tank, frame, mesh,
            uv_mesh.reshape(n, n_vertices, 2), ok_mesh, uv_kp.reshape(n, 5, 2), uv_end.reshape(n, 5, 2), water,
        )
        truths[side] = [
            truth.measure(layers[i], uv_kp.reshape(n, 5, 2)[i], kp_depth[i], pose.forward[i], pose.up[i], image, fish_ids, clip.statics[side].depth)
            for i in range(n)
        ]
        images[side] = sensor.finish(image, view, tank.optics, rng, noise)
    return PairResult(images, truths, kp, pose, frame.velocity)
