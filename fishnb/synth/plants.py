"""Plants, rocks and driftwood as flat 3D polygons in tank coordinates.

Every prop is a list of planar polygons (a leaf blade, a stem segment, a
facet of a rock): ``vertices`` concatenated, ``start`` offsets, an albedo
(linear RGB) and whether it is two-sided (leaves) or a facet of a closed
solid (culled when it faces away).  The renderer projects all vertices
through the glass once per clip and paints the polygons far to near.

Plant forms after common aquarium plants: ribbon leaves (Vallisneria), stem
plants with whorls of small leaves (Rotala, Hygrophila), rosettes of broad
leaves (Echinodorus, Anubias).
"""

from typing import NamedTuple

import numpy as np

from fishnb.synth.vectors import cross

GREENS = np.array(
    [[0.05, 0.16, 0.03], [0.09, 0.24, 0.05], [0.04, 0.11, 0.03], [0.14, 0.26, 0.06], [0.10, 0.12, 0.03], [0.16, 0.20, 0.05]]
)


class Props(NamedTuple):
    """Polygons of the static scene (tank coordinates, mm)."""

    vertices: np.ndarray  # (V, 3)
    start: np.ndarray  # (P + 1,) polygon p is vertices[start[p]:start[p+1]]
    albedo: np.ndarray  # (P, 3)
    two_sided: np.ndarray  # (P,) bool

    @classmethod
    def empty(cls) -> "Props":
        return cls(np.zeros((0, 3)), np.zeros(1, int), np.zeros((0, 3)), np.zeros(0, bool))

    @classmethod
    def from_polygons(cls, polygons: list, albedos: list, two_sided: list) -> "Props":
        if not polygons:
            return cls.empty()
        sizes = [len(p) for p in polygons]
        return cls(np.concatenate(polygons), np.concatenate([[0], np.cumsum(sizes)]), np.asarray(albedos, float), np.asarray(two_sided, bool))

    @property
    def count(self) -> int:
        return len(self.start) - 1


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _orthogonal(direction, rng):
    """A random unit vector orthogonal to ``direction``."""
    v = _unit(rng.normal(size=3))
    v -= (v @ direction) * direction
    return _unit(v)


def ribbon(base, direction0, length, width, droop, twist, rng, n: int = 12) -> np.ndarray:
    """A ribbon leaf from ``base``: its centreline bends by ``droop`` (rad) and its blade twists by ``twist``."""
    up = np.array([0.0, -1.0, 0.0])
    bend_axis = _unit(cross(direction0, up + 1e-3)) if abs(direction0 @ up) < 0.999 else np.array([1.0, 0, 0])
    t = np.linspace(0.0, 1.0, n)[:, None]
    d = _unit(direction0 * np.cos(droop * t) + cross(bend_axis, direction0) * np.sin(droop * t))
    across0 = _orthogonal(direction0, rng)
    across = across0 * np.cos(twist * t) + cross(d, across0) * np.sin(twist * t)
    across = _unit(across - np.sum(across * d, axis=1, keepdims=True) * d)
    points = base + np.concatenate([np.zeros((1, 3)), np.cumsum(d[1:] * length / (n - 1), axis=0)])
    t = t[:, 0]
    half = 0.5 * width * np.minimum(1.0, (1 - t) / 0.25) ** 0.6 * (0.8 + 0.2 * np.minimum(1, t / 0.1))
    edge = across * np.maximum(half, 0.05 * width)[:, None]
    return np.concatenate([points + edge, (points - edge)[::-1]])


def blades(bases, directions, lengths, widths, rng, n: int = 8) -> np.ndarray:
    """``(m, 2n, 3)`` flat pointed leaf blades from ``bases`` along unit ``directions``, slightly cupped."""
    bases, directions = np.atleast_2d(bases), np.atleast_2d(directions)
    m = len(bases)
    across = _unit(cross(directions, rng.normal(size=(m, 3))))
    t = np.linspace(0.0, 1.0, n)
    half = 0.5 * np.asarray(widths, float).reshape(m, 1) * np.sin(np.pi * t)[None, :] ** 0.8
    half[:, 0] = 0.08 * np.asarray(widths, float).reshape(m)
    lengths = np.asarray(lengths, float).reshape(m, 1)
    normal = cross(directions, across)
    curl = rng.uniform(-0.15, 0.15, (m, 1)) * lengths * t[None, :] ** 2
    axis = bases[:, None, :] + (t[None, :] * lengths)[..., None] * directions[:, None, :] + curl[..., None] * normal[:, None, :]
    edge = half[..., None] * across[:, None, :]
    return np.concatenate([axis + edge, (axis - edge)[:, ::-1]], axis=1)


def _tilted(up_angle_max, rng):
    """A direction within ``up_angle_max`` (rad) of tank up (``-b``)."""
    polar = rng.uniform(0, up_angle_max)
    azimuth = rng.uniform(0, 2 * np.pi)
    return np.array([np.sin(polar) * np.cos(azimuth), -np.cos(polar), np.sin(polar) * np.sin(azimuth)])


def vallisneria(base, colour, surface_b, rng, polygons, albedos, sided, leaves=(5, 16)):
    for _ in range(rng.integers(*leaves)):
        direction = _tilted(0.45, rng)
        length = min(rng.uniform(100, 380), 0.95 * (base[1] - surface_b))
        if length < 30:
            continue
        outline = ribbon(base + rng.normal(0, 6, 3) * [1, 0, 1], direction, length, rng.uniform(4, 10), rng.uniform(-0.6, 0.6), rng.uniform(-2.0, 2.0), rng)
        polygons.append(outline)
        albedos.append(colour * rng.uniform(0.7, 1.3, 3))
        sided.append(True)


def stem_plant(base, colour, surface_b, rng, polygons, albedos, sided):
    for _ in range(rng.integers(2, 6)):
        root = base + rng.normal(0, 12, 3) * [1, 0, 1]
        height = min(rng.uniform(80, 320), 0.95 * (root[1] - surface_b))
        if height < 30:
            continue
        direction = _tilted(0.25, rng)
        polygons.append(ribbon(root, direction, height, rng.uniform(1.5, 3.0), rng.uniform(-0.3, 0.3), 0.0, rng, n=6))
        albedos.append(colour * 0.8)
        sided.append(True)
        # Whorls of 2-4 small leaves every 8-16 mm, smaller at the base and the tip.
        whorl = int(rng.integers(2, 5))
        node_h = np.arange(rng.uniform(8, 16), height, rng.uniform(8, 16))
        if len(node_h) == 0:
            continue
        node_i = np.repeat(np.arange(len(node_h)), whorl)
        azimuth = 2 * np.pi * np.tile(np.arange(whorl), len(node_h)) / whorl + 0.7 * node_i
        out = np.stack([np.cos(azimuth), np.zeros_like(azimuth), np.sin(azimuth)], axis=1)
        leaf_dir = _unit(out + direction * rng.uniform(0.3, 1.2, (len(out), 1)))
        h = node_h[node_i]
        scale = rng.uniform(10, 30) * (0.6 + 0.4 * np.sin(np.pi * np.minimum(1, h / height)))
        leaves = blades(root + h[:, None] * direction, leaf_dir, scale, scale * rng.uniform(0.2, 0.4, len(h)), rng, n=6)
        polygons.extend(leaves)
        albedos.extend(colour * rng.uniform(0.8, 1.3, (len(leaves), 3)))
        sided.extend([True] * len(leaves))


def rosette(base, colour, surface_b, rng, polygons, albedos, sided):
    for _ in range(rng.integers(5, 13)):
        direction = _tilted(1.1, rng)
        petiole = rng.uniform(10, 60)
        length = rng.uniform(40, 130)
        tip = base + direction * petiole
        if tip[1] - length * 0.6 < surface_b:
            continue
        polygons.append(ribbon(base, direction, petiole, 2.5, 0.0, 0.0, rng, n=3))
        albedos.append(colour * 0.7)
        sided.append(True)
        leaf_dir = _unit(direction + _tilted(0.8, rng) * 0.5)
        polygons.append(blades(tip, leaf_dir, length, length * rng.uniform(0.25, 0.5), rng, n=10)[0])
        albedos.append(colour * rng.uniform(0.6, 1.1, 3))
        sided.append(True)


def rock(centre, radii, colour, rng, polygons, albedos, sided, n_lat: int = 9, n_lon: int = 16):
    """A lumpy ellipsoid (sunk into the gravel) as outward-facing quads; smooth low-order lumps."""
    lat = np.linspace(-np.pi / 2, np.pi / 2, n_lat)
    lon = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    lumps = np.ones((n_lat, n_lon))
    for order in (1, 2, 3):
        lumps += 0.1 / order * rng.normal() * np.cos(lat)[:, None] ** order * np.cos(order * lon + rng.uniform(0, 2 * np.pi))[None, :]
    lumps += 0.03 * rng.normal(size=(n_lat, n_lon)) * np.cos(lat)[:, None]
    x = np.cos(lat)[:, None] * np.cos(lon)[None, :]
    z = np.cos(lat)[:, None] * np.sin(lon)[None, :]
    y = np.sin(lat)[:, None] * np.ones_like(lon)[None, :]
    grid = np.stack([x, y, z], -1) * lumps[..., None] * radii + centre
    for i in range(n_lat - 1):
        for j in range(n_lon):
            j1 = (j + 1) % n_lon
            polygons.append(np.stack([grid[i, j], grid[i, j1], grid[i + 1, j1], grid[i + 1, j]]))
            albedos.append(colour * rng.uniform(0.93, 1.07))
            sided.append(False)


def driftwood(start, direction, length, radius, colour, rng, polygons, albedos, sided, n_seg: int = 10, n_around: int = 8):
    """A bent branch: a tube of quads along a wandering centreline."""
    points, d = [start], _unit(direction)
    for _ in range(n_seg):
        d = _unit(d + rng.normal(0, 0.15, 3))
        points.append(points[-1] + d * length / n_seg)
    points = np.asarray(points)
    tangents = _unit(np.gradient(points, axis=0))
    ref = _orthogonal(tangents[0], rng)
    rings = []
    for p, t in zip(points, tangents):
        u = _unit(ref - (ref @ t) * t)
        v = cross(t, u)
        phi = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
        r = radius * rng.uniform(0.85, 1.15)
        rings.append(p + r * (np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * v))
    for i in range(n_seg):
        for j in range(n_around):
            j1 = (j + 1) % n_around
            polygons.append(np.stack([rings[i][j], rings[i + 1][j], rings[i + 1][j1], rings[i][j1]]))
            albedos.append(colour * rng.uniform(0.7, 1.2))
            sided.append(False)


def random_props(rng: np.random.Generator, tank, lateral_range) -> Props:
    """Plants, rocks and wood standing on the gravel, mostly in the back half, some near the glass.

    ``lateral_range(depth_mm) -> (a_min, a_max)`` is the width the cameras see at that depth.
    """
    polygons, albedos, sided = [], [], []
    white = tank.scene.white_wall
    n_plants = rng.integers(2, 7) if white else rng.integers(4, 10)
    for i in range(n_plants):
        # Now and then one plant stands close to the glass (large and out of focus).
        near = i == 0 and rng.uniform() < 0.25
        depth = rng.uniform(60, 160) if near else tank.back_mm - rng.uniform(10, 0.55 * tank.back_mm)
        a_min, a_max = lateral_range(depth)
        colour = GREENS[rng.integers(len(GREENS))] * rng.uniform(0.7, 1.4)
        if near:
            # A few ribbons at one side of the view, as when a plant grows in a front corner.
            side = a_min + (a_max - a_min) * (rng.uniform(0.0, 0.2) if rng.uniform() < 0.5 else rng.uniform(0.8, 1.0))
            vallisneria(np.array([side, tank.floor_b(depth) + 5, depth]), colour, tank.surface_mm, rng, polygons, albedos, sided, leaves=(2, 6))
            continue
        base = np.array([rng.uniform(a_min - 30, a_max + 30), tank.floor_b(depth) + 5, depth])
        form = rng.choice([vallisneria, stem_plant, rosette], p=[0.4, 0.35, 0.25])
        form(base, colour, tank.surface_mm, rng, polygons, albedos, sided)
    for _ in range(rng.integers(0, 3 if white else 5)):
        depth = rng.uniform(220, tank.back_mm - 20)
        a_min, a_max = lateral_range(depth)
        radii = rng.uniform(10, 35) * np.array([1, rng.uniform(0.4, 0.8), rng.uniform(0.6, 1.0)])
        centre = np.array([rng.uniform(a_min, a_max), tank.floor_b(depth) + 0.3 * radii[1], depth])
        grey = rng.uniform(0.05, 0.2) * np.array([1.0, rng.uniform(0.9, 1.0), rng.uniform(0.75, 1.0)])
        rock(centre, radii, grey, rng, polygons, albedos, sided)
    for _ in range(rng.integers(0, 2 if white else 3)):
        depth = rng.uniform(150, tank.back_mm - 30)
        a_min, a_max = lateral_range(depth)
        start = np.array([rng.uniform(a_min, a_max), tank.floor_b(depth), depth])
        direction = np.array([rng.uniform(-1, 1), -rng.uniform(0.2, 1.0), rng.uniform(-0.5, 0.5)])
        brown = rng.uniform(0.05, 0.15) * np.array([1.0, 0.7, 0.45])
        driftwood(start, direction, rng.uniform(80, 250), rng.uniform(5, 18), brown, rng, polygons, albedos, sided)
    return Props.from_polygons(polygons, albedos, sided)
