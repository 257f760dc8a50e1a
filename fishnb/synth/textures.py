"""Procedural textures of a tank's surfaces: gravel, a busy back wall, white paper, the water surface, flat grey.

Textures are square uint8 RGB images whose texels are ``texel_mm`` wide, so
pebble and leaf sizes are physical; they are drawn with OpenCV primitives and
blurred noise (no per-pixel Python).  A :class:`TextureBank` makes a few of
each kind once per dataset and hands them out with a random colour gain; the
tank places each at a random offset, angle and mirror image, which keeps
per-clip cost low and variety high.
"""

import cv2
import numpy as np

# New kinds go at the end: a kind's index seeds its textures.
KINDS = ("gravel", "busy", "paper", "surface", "flat")


def smooth_noise(rng: np.random.Generator, size: int, cell_px: float, channels: int = 1) -> np.ndarray:
    """Band-limited noise in [-1, 1]: random values on a ``cell_px`` grid, bicubically upsampled."""
    n = max(2, int(np.ceil(size / cell_px)) + 3)
    coarse = rng.uniform(-1, 1, (n, n, channels)).astype(np.float32)
    big = cv2.resize(coarse, (int(n * cell_px), int(n * cell_px)), interpolation=cv2.INTER_CUBIC)
    big = big.reshape(big.shape[0], big.shape[1], channels)
    return np.clip(big[:size, :size], -1, 1)


def _fractal(rng, size, cells, weights) -> np.ndarray:
    return sum(w * smooth_noise(rng, size, c)[..., 0] for c, w in zip(cells, weights))


def gravel(rng: np.random.Generator, size: int, texel_mm: float) -> np.ndarray:
    """Aquarium gravel: tightly packed rounded pebbles of 2-9 mm in natural colours, lit from above.

    Pebbles are ellipses inside the Voronoi cells of random seeds (one
    distance transform with labels), shaded as domes; gaps between them are dark.
    """
    palette = np.array(
        [[170, 152, 124], [140, 112, 80], [96, 86, 74], [66, 60, 54], [185, 176, 162], [120, 100, 70], [48, 44, 40], [150, 140, 128]], float
    )
    weights = rng.dirichlet(np.ones(len(palette)) * 0.8)
    mean_mm = rng.uniform(4.0, 8.0)
    count = int((size * texel_mm) ** 2 / mean_mm**2)
    seeds = rng.integers(0, size, (count, 2))
    source = np.ones((size, size), np.uint8)
    source[seeds[:, 1], seeds[:, 0]] = 0
    _, labels = cv2.distanceTransformWithLabels(source, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
    seed_y, seed_x = np.nonzero(source == 0)  # label k is the k-th zero pixel in raster order
    k = len(seed_x)
    radius = np.clip(rng.lognormal(np.log(0.6 * mean_mm), 0.3, k) / texel_mm, 1.0, None).astype(np.float32)
    angle = rng.uniform(0, np.pi, k).astype(np.float32)
    aspect = rng.uniform(0.6, 1.0, k).astype(np.float32)
    colour = (palette[rng.choice(len(palette), k, p=weights)] * rng.uniform(0.75, 1.2, (k, 1))).astype(np.float32)
    index = labels - 1
    ys, xs = np.mgrid[0:size, 0:size].astype(np.float32)
    dx, dy = xs - seed_x[index], ys - seed_y[index]
    r, c, s_ = radius[index], np.cos(angle)[index], np.sin(angle)[index]
    u = (dx * c + dy * s_) / r
    v = (-dx * s_ + dy * c) / (r * aspect[index])
    rho2 = u * u + v * v
    dome = np.sqrt(np.clip(1 - rho2, 0, 1))
    light = 1 + 0.3 * np.clip(-(dx + dy) / (1.41 * r), -1, 1)
    shade = np.where(rho2 < 1, (0.5 + 0.5 * dome) * light, 0.35)
    image = colour[index] * shade[..., None]
    shade_low = 1 + 0.15 * _fractal(rng, size, [40 / texel_mm, 8 / texel_mm], [0.7, 0.3])
    return np.clip(image * shade_low[..., None], 0, 255).astype(np.uint8)


def leaf_outline(centre, length, width, angle, n: int = 9) -> np.ndarray:
    """``(2n, 2)`` outline of a pointed (lanceolate) leaf in a 2D image, base at ``centre``."""
    t = np.linspace(0.0, 1.0, n)
    half = 0.5 * width * np.sin(np.pi * t) ** 0.7 * (1 - 0.3 * t)
    along = np.concatenate([t, t[::-1]]) * length
    across = np.concatenate([half, -half[::-1]])
    c, s = np.cos(angle), np.sin(angle)
    return np.stack([centre[0] + along * c - across * s, centre[1] + along * s + across * c], axis=1)


def _draw_leaves(image, rng, count, length_px, colours, aa=cv2.LINE_AA):
    for _ in range(count):
        centre = rng.uniform(0, image.shape[0], 2)
        length = rng.uniform(*length_px)
        angle = rng.uniform(0, 2 * np.pi)
        outline = leaf_outline(centre, length, length * rng.uniform(0.15, 0.45), angle)
        colour = colours[rng.integers(len(colours))] * rng.uniform(0.5, 1.4)
        points = np.round(outline * 16).astype(np.int32)
        cv2.fillPoly(image, [points], tuple(float(v) for v in np.clip(colour, 0, 255)), aa, 4)
        half = points[: len(points) // 2]
        cv2.fillPoly(image, [np.concatenate([half, half[-1:] * 0 + points[:1]])], tuple(float(v) for v in np.clip(colour * 0.8, 0, 255)), aa, 4)


def busy_wall(rng: np.random.Generator, size: int, texel_mm: float) -> np.ndarray:
    """A visually busy back wall (a background poster, algae and plants behind the glass)."""
    hue = rng.uniform(-1, 1)
    base = np.array([40 + 15 * hue, 55 + 10 * hue, 35 - 10 * hue]) * rng.uniform(0.7, 1.4)
    noise = smooth_noise(rng, size, 60 / texel_mm, 3) * 0.6 + smooth_noise(rng, size, 12 / texel_mm, 3) * 0.4
    image = np.clip(base[None, None, :] * (1 + 0.6 * noise), 0, 255).astype(np.uint8)
    area_mm2 = (size * texel_mm) ** 2
    greens = np.array([[40, 90, 30], [70, 110, 40], [30, 60, 30], [90, 120, 60], [60, 50, 30], [110, 100, 70], [25, 35, 20]])
    # Out-of-focus plants and rocks far behind, then sharper leaves in front.
    for per_mm2, length_mm, blur_mm in ((1 / 2500, (30, 120), 5.0), (1 / 1500, (15, 60), 1.5), (1 / 1500, (8, 40), 0.0)):
        _draw_leaves(image, rng, int(area_mm2 * per_mm2), (length_mm[0] / texel_mm, length_mm[1] / texel_mm), greens)
        if blur_mm:
            image = cv2.GaussianBlur(image, (0, 0), blur_mm / texel_mm)
    # Light specks and streaks: reflections and debris that look a little like fish.
    for _ in range(int(area_mm2 / 15000)):
        x, y = rng.uniform(0, size, 2)
        ln = rng.uniform(5, 25) / texel_mm
        a = rng.uniform(0, np.pi)
        tip = (int(x + ln * np.cos(a)), int(y + ln * np.sin(a)))
        cv2.line(image, (int(x), int(y)), tip, tuple(float(v) for v in rng.uniform(70, 130) * np.array([0.95, 1.0, 0.9])), max(1, int(rng.uniform(0.8, 2.5) / texel_mm)), cv2.LINE_AA)
    grain = 1 + 0.12 * smooth_noise(rng, size, 1.5 / texel_mm)[..., 0]
    return np.clip(image * grain[..., None], 0, 255).astype(np.uint8)


def white_paper(rng: np.random.Generator, size: int, texel_mm: float) -> np.ndarray:
    """White paper taped to the back wall: near-uniform white, faint fibres, sheet seams and creases."""
    white = rng.uniform(215, 245) * np.array([1.0, rng.uniform(0.97, 1.0), rng.uniform(0.92, 1.0)])
    fibre = smooth_noise(rng, size, 1.0 / texel_mm)[..., 0] * 0.015 + smooth_noise(rng, size, 30 / texel_mm)[..., 0] * 0.04
    image = white[None, None, :] * (1 + fibre[..., None])
    # Sheet seams (vertical edges of A-format sheets) and soft creases.
    sheet_px = rng.uniform(210, 297) / texel_mm
    for x in np.arange(rng.uniform(0, sheet_px), size, sheet_px):
        cv2.line(image, (int(x), 0), (int(x + rng.uniform(-20, 20)), size), (float(white[0]) * 0.9,) * 3, max(1, int(0.6 / texel_mm)), cv2.LINE_AA)
    for _ in range(rng.integers(0, 4)):
        p = rng.uniform(0, size, 4).astype(int)
        cv2.line(image, (p[0], p[1]), (p[2], p[3]), (float(white[0]) * 0.97,) * 3, max(1, int(2 / texel_mm)), cv2.LINE_AA)
    image = cv2.GaussianBlur(image.astype(np.float32), (0, 0), max(0.5, 0.3 / texel_mm))
    return np.clip(image, 0, 255).astype(np.uint8)


def water_surface(rng: np.random.Generator, size: int, texel_mm: float) -> np.ndarray:
    """The underside of the water surface: a bright, rippled mirror."""
    ripple = _fractal(rng, size, [25 / texel_mm, 6 / texel_mm], [0.6, 0.4])
    bright = np.array([175, 182, 178]) * rng.uniform(0.8, 1.1)
    return np.clip(bright[None, None, :] * (1 + 0.25 * ripple[..., None]), 0, 255).astype(np.uint8)


def flat_grey(rng: np.random.Generator, size: int, texel_mm: float) -> np.ndarray:
    """A uniform light grey (the known-answer scene ``plain``): one neutral level in 170-230."""
    return np.full((size, size, 3), round(rng.uniform(170, 230)), np.uint8)


_MAKERS = {"gravel": gravel, "busy": busy_wall, "paper": white_paper, "surface": water_surface, "flat": flat_grey}
_SHARED: dict = {}


class TextureBank:
    """A few textures of each kind, made lazily and deterministically from one seed.

    ``texel_mm`` and ``size`` scale with the image resolution, so a
    quarter-size dataset draws quarter-size textures with the same physical
    content.
    """

    def __init__(self, seed: int, texel_mm: float, size: int, per_kind: int = 3):
        self.seed, self.texel_mm, self.size, self.per_kind = seed, texel_mm, size, per_kind
        self._cache: dict[tuple[str, int], np.ndarray] = {}

    @classmethod
    def shared(cls, seed: int, texel_mm: float, size: int) -> "TextureBank":
        """One bank per (seed, texel, size) in a process, so repeated runs do not redraw textures."""
        key = (seed, round(texel_mm, 9), size)
        if key not in _SHARED:
            _SHARED[key] = cls(seed, texel_mm, size)
        return _SHARED[key]

    def fill(self, kinds=KINDS) -> "TextureBank":
        """Make every texture of ``kinds`` now (otherwise each is made the first time it is drawn)."""
        for kind in kinds:
            for index in range(self.per_kind):
                self._make(kind, index)
        return self

    def textures(self) -> dict:
        """The textures made so far, to hand to another process's bank."""
        return dict(self._cache)

    def adopt(self, textures: dict) -> None:
        """Take textures made by another bank of the same seed and size."""
        self._cache.update(textures)

    def _make(self, kind: str, index: int) -> np.ndarray:
        key = (kind, index)
        if key not in self._cache:
            maker_rng = np.random.default_rng([self.seed, KINDS.index(kind), index])
            self._cache[key] = _MAKERS[kind](maker_rng, self.size, self.texel_mm)
        return self._cache[key]

    def get(self, kind: str, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """One texture of ``kind`` (shared, do not modify) and a random colour gain (3,) to render it with."""
        image = self._make(kind, int(rng.integers(self.per_kind)))
        return image, rng.uniform(0.85, 1.15) * rng.uniform(0.97, 1.03, 3)
