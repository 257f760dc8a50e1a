"""Where fish are in a tank and how they swim from frame to frame.

Placement follows what tank recordings show: fish all over both images
(including partly outside them), at 40-400 mm behind the glass with more of
them far away, a quarter close to the back wall, a third among the plants,
loose groups that swim the same way (and hide each other), every heading
including head-on.  Motion is smooth: heading and speed follow
Ornstein-Uhlenbeck processes (turn rates decorrelate in ~0.8 s), fish turn
away from the glass, the walls, the floor and the surface, and bend into a
C while turning; the tail wave's phase is random per frame (at a few frames
per second it aliases anyway).  About one fish in eight darts at 3-7 body
lengths per second, the rest cruise at 0.4-2.
"""

from typing import NamedTuple

import numpy as np

from fishnb.synth.batch import backproject_rays
from fishnb.synth.fish import FishPose
from fishnb.synth.tank import Tank
from fishnb.synth.vectors import cross

DEPTH_MM = (40.0, 400.0)
TURN_TAU_S, TURN_SIGMA = 0.8, 0.8  # yaw-rate OU process: time constant (s) and stationary sd (rad/s)
SPEED_TAU_S = 1.0
MAX_PITCH = 0.8


class Swimmers(NamedTuple):
    """State of ``n`` fish in tank coordinates (mm, rad, mm/s)."""

    fish: np.ndarray  # (n,) population index
    centre: np.ndarray  # (n, 3) mid-body point
    yaw: np.ndarray  # heading in the (a, d) plane, 0 = +a (to the right)
    pitch: np.ndarray  # > 0 nose up
    roll: np.ndarray
    speed: np.ndarray
    cruise: np.ndarray  # preferred speed
    yaw_rate: np.ndarray
    length_mm: np.ndarray
    height: np.ndarray
    bend_s: np.ndarray
    bend_phase: np.ndarray

    def forward(self) -> np.ndarray:
        """Unit heading (tank coordinates; ``b`` points down)."""
        c = np.cos(self.pitch)
        return np.stack([c * np.cos(self.yaw), -np.sin(self.pitch), c * np.sin(self.yaw)], axis=1)

    def up(self) -> np.ndarray:
        """Unit dorsal direction: tank-up made orthogonal to the heading, then rolled about it."""
        f = self.forward()
        tank_up = np.array([0.0, -1.0, 0.0])
        up = tank_up - (f @ tank_up)[:, None] * f
        up /= np.linalg.norm(up, axis=1, keepdims=True)
        side = cross(up, f)
        return np.cos(self.roll)[:, None] * up + np.sin(self.roll)[:, None] * side


def pose(state: Swimmers, tank: Tank) -> FishPose:
    """World-frame pose (mouth, forward, up, bend) of the swimmers."""
    frame = tank.frame
    f_tank, up_tank = state.forward(), state.up()
    f_world, up_world = f_tank @ frame.R_world_tank.T, up_tank @ frame.R_world_tank.T
    mouth = frame.to_world(state.centre + 0.5 * state.length_mm[:, None] * f_tank)
    # Turning fish bend into a C towards the turn.
    bend_c = np.clip(0.5 * state.yaw_rate, -1.2, 1.2)
    return FishPose(mouth, f_world, up_world, state.length_mm, bend_c, state.bend_s, state.bend_phase, state.height)


def velocity(state: Swimmers, tank: Tank) -> np.ndarray:
    """World velocity (mm/s)."""
    return (state.forward() * state.speed[:, None]) @ tank.frame.R_world_tank.T


def _inside(tank: Tank, points: np.ndarray, margin: float = 3.0) -> np.ndarray:
    """Points (tank, ``(..., 3)``) within 40-400 mm of the glass, in front of the wall, in the water."""
    d, b = points[..., 2], points[..., 1]
    far = min(DEPTH_MM[1], tank.back_mm - 5.0)
    return (d >= DEPTH_MM[0]) & (d <= far) & (b > tank.surface_mm + margin) & (b < tank.floor_b(d) - margin)


def _body_points(centre, forward, length):
    t = np.linspace(-0.5, 0.5, 5)
    return centre[:, None, :] + (t[None, :, None] * length[:, None, None]) * forward[:, None, :]


def _random_pixels_rays(rng, views, tank, n):
    """Rays (tank coordinates) through ``n`` random pixels, shared out over the views, 8 % beyond each border."""
    parts = []
    for k, view in enumerate(views):
        count = n // len(views) + (k < n % len(views))
        w, h = view.size
        uv = np.stack([rng.uniform(-0.08, 1.08, count) * w, rng.uniform(-0.08, 1.08, count) * h], axis=1)
        parts.append(backproject_rays(view.camera, view.port, uv))
    origin, direction, valid = (np.concatenate(a) for a in zip(*parts))
    order = rng.permutation(n)
    origin, direction, valid = origin[order], direction[order], valid[order]
    return tank.frame.from_world(np.nan_to_num(origin)), np.nan_to_num(direction) @ tank.frame.R_world_tank, valid


def place(rng: np.random.Generator, tank: Tank, views, fish: np.ndarray, length_mm: np.ndarray, height: np.ndarray) -> Swimmers:
    """Put the given fish into the tank, spread over the images of ``views`` (see the module docstring)."""
    n = len(fish)
    leaves = _leaf_centres(tank)
    # Candidate centres: many more than needed, drawn in one batch of rays.
    m = 8 * n + 64
    origin, direction, valid = _random_pixels_rays(rng, views, tank, m)
    far = min(DEPTH_MM[1], tank.back_mm - 8.0)
    mode = rng.choice(3, m, p=[0.5, 0.25, 0.25])
    depth = np.where(mode == 1, rng.uniform(far - 70, far, m), DEPTH_MM[0] + (far - DEPTH_MM[0]) * np.sqrt(rng.uniform(0, 1, m)))
    t = (depth - origin[:, 2]) / direction[:, 2]
    candidates = origin + t[:, None] * direction
    if len(leaves):
        # Beside or in front of a leaf rather than inside the plant.
        side = rng.normal(0, 1, (m, 3)) * [1, 0.5, 0]
        side *= (25 + 35 * rng.uniform(0, 1, (m, 1))) / np.maximum(np.linalg.norm(side, axis=1, keepdims=True), 1e-9)
        near_plant = leaves[rng.integers(len(leaves), size=m)] + side - [0, 0, 1] * rng.uniform(0, 40, (m, 1))
        use = (mode == 2) & (near_plant[:, 2] > DEPTH_MM[0] + 10) & (near_plant[:, 2] < far - 5)
        candidates[use] = near_plant[use]
    ok = valid & np.isfinite(candidates).all(axis=1)
    candidates = candidates[ok]
    yaw = rng.uniform(0, 2 * np.pi, n)
    pitch = np.clip(rng.normal(0, 0.25, n), -MAX_PITCH, MAX_PITCH)
    centres = np.full((n, 3), np.nan)
    kept = np.zeros(n, bool)
    pick = 0
    for i in range(n):
        for _ in range(30):
            if i > 0 and kept[i - 1] and rng.uniform() < 0.35:
                # A loose group: near the previous fish, heading roughly the same way.
                centre = centres[i - 1] + rng.normal(0, 0.7, 3) * length_mm[i]
                yaw[i] = yaw[i - 1] + rng.normal(0, 0.3)
            elif pick < len(candidates):
                centre = candidates[pick]
                pick += 1
            else:
                break
            c = np.cos(pitch[i])
            forward = np.array([c * np.cos(yaw[i]), -np.sin(pitch[i]), c * np.sin(yaw[i])])
            body = _body_points(centre[None], forward[None], length_mm[i : i + 1])[0]
            if not _inside(tank, body).all():
                continue
            if kept.any() and _overlaps(body, centres[kept], yaw[kept], pitch[kept], length_mm[kept], length_mm[i]):
                continue
            centres[i], kept[i] = centre, True
            break
    cruise = rng.uniform(0.4, 2.0, n) * length_mm
    # Most fish cruise; some dart (3-7 body lengths per second) and blur in the exposure.
    speed = np.where(rng.uniform(size=n) < 0.12, rng.uniform(3.0, 7.0, n) * length_mm, cruise * rng.lognormal(0, 0.5, n))
    return Swimmers(
        fish=np.asarray(fish)[kept],
        centre=centres[kept],
        yaw=yaw[kept],
        pitch=pitch[kept],
        roll=rng.normal(0, 0.15, n)[kept],
        speed=speed[kept],
        cruise=cruise[kept],
        yaw_rate=rng.normal(0, TURN_SIGMA, n)[kept],
        length_mm=np.asarray(length_mm, float)[kept],
        height=np.asarray(height, float)[kept],
        bend_s=rng.uniform(0.0, 0.35, n)[kept],
        bend_phase=rng.uniform(0, 1, n)[kept],
    )


def _overlaps(body, centres, yaw, pitch, lengths, length) -> bool:
    c = np.cos(pitch)
    forward = np.stack([c * np.cos(yaw), -np.sin(pitch), c * np.sin(yaw)], axis=1)
    others = _body_points(centres, forward, lengths)
    gap = np.linalg.norm(others[:, :, None, :] - body[None, None, :, :], axis=-1).min(axis=(1, 2))
    return bool(np.any(gap < 0.09 * (lengths + length)))


def _leaf_centres(tank: Tank) -> np.ndarray:
    props = tank.props
    if props.count == 0:
        return np.zeros((0, 3))
    counts = np.diff(props.start)[:, None]
    centres = np.add.reduceat(props.vertices, props.start[:-1], axis=0) / counts
    return centres[props.two_sided]


def _ou(value, mean, tau, sigma, dt, rng):
    decay = np.exp(-dt / tau)
    return mean + (value - mean) * decay + sigma * np.sqrt(1 - decay**2) * rng.normal(size=np.shape(value))


def step(rng: np.random.Generator, state: Swimmers, tank: Tank, dt: float) -> Swimmers:
    """Advance every fish by ``dt`` seconds."""
    yaw_rate = _ou(state.yaw_rate, 0.0, TURN_TAU_S, TURN_SIGMA, dt, rng)
    pitch = np.clip(_ou(state.pitch, 0.0, 1.5, 0.25, dt, rng), -MAX_PITCH, MAX_PITCH)
    speed = np.clip(_ou(state.speed, state.cruise, SPEED_TAU_S, 0.4 * state.cruise, dt, rng), 0.0, 6 * state.length_mm)
    yaw = state.yaw + yaw_rate * dt
    moved = state._replace(yaw=yaw, pitch=pitch, speed=speed, yaw_rate=yaw_rate)
    forward = moved.forward()
    # Fish that would leave the water volume turn back: mirror the offending heading component.
    ahead = _body_points(state.centre + forward * speed[:, None] * dt, forward, state.length_mm)
    leaving = ~_inside(tank, ahead, margin=5.0).all(axis=1)
    if leaving.any():
        d = ahead[..., 2]
        too_near = (d < DEPTH_MM[0] + 5).any(axis=1)
        too_far = (d > min(DEPTH_MM[1], tank.back_mm - 5.0) - 5).any(axis=1)
        flip_depth = leaving & ((too_near & (forward[:, 2] < 0)) | (too_far & (forward[:, 2] > 0)))
        forward[flip_depth, 2] *= -1
        vertical = leaving & ~flip_depth
        forward[vertical, 1] *= -1
        yaw = np.where(leaving, np.arctan2(forward[:, 2], forward[:, 0]), yaw)
        pitch = np.where(leaving, -np.arcsin(np.clip(forward[:, 1], -1, 1)) * 0.5, pitch)
        moved = moved._replace(yaw=yaw, pitch=pitch)
        forward = moved.forward()
    centre = state.centre + forward * speed[:, None] * dt
    return moved._replace(centre=centre, bend_s=rng.uniform(0.0, 0.35, len(speed)), bend_phase=rng.uniform(0, 1, len(speed)))
