"""A ricefish (Oryzias) body: bent centreline, mesh, fins, eyes and colours.

A fish is a tube around a centreline of arc length ``L`` (mouth -> caudal
fin tip) that bends sideways.  With ``s`` the arc fraction, the tangent
turns in the lateral plane by

    theta(s) = bend_c s + bend_s s sin(2 pi (s - bend_phase))

(a C-bend for turning plus a travelling tail wave), so the centreline is
``c(s) = mouth + L int_0^s (-cos theta forward + sin theta lateral) ds``.
Cross-sections are ellipses with the half-heights and half-width of a
slender ricefish (upper/lower profiles differ); the caudal, dorsal, anal and
pelvic fins are membranes in the body's sagittal plane.  Keypoints sit at
``c(s_k) + h_k L up`` with the fractions of :mod:`fishnb.synth.keypoints`, so
a straight fish reproduces :func:`fishnb.synth.keypoints.fish_keypoints`.
"""

from typing import NamedTuple

import numpy as np

from fishnb.keypoints import KEYPOINTS, fish_length
from fishnb.synth.keypoints import BODY_FRACTIONS
from fishnb.synth.vectors import cross

# Body profile of a ricefish, fractions of the total length (mouth -> caudal tip).
# A flat-topped head with an upturned mouth, the deepest point before mid-body, a slender peduncle.
PROFILE_S = np.array([0.0, 0.03, 0.08, 0.15, 0.25, 0.35, 0.45, 0.58, 0.70, 0.80, 0.84])
PROFILE_UPPER = np.array([0.0, 0.019, 0.040, 0.054, 0.068, 0.076, 0.075, 0.062, 0.046, 0.035, 0.033])
PROFILE_LOWER = np.array([0.0, 0.011, 0.034, 0.054, 0.076, 0.086, 0.086, 0.068, 0.047, 0.035, 0.033])
PROFILE_WIDTH = np.array([0.0, 0.013, 0.030, 0.044, 0.052, 0.052, 0.046, 0.035, 0.024, 0.014, 0.010])
BODY_END = 0.84  # the peduncle; the caudal fin spans BODY_END .. 1
EYE_S, EYE_UP = BODY_FRACTIONS["eye"]
EYE_RADIUS = 0.027  # ricefish have large eyes, about a third of the head's length across
PUPIL = 0.65  # pupil radius / eye radius

# Mesh resolution: stations along the body and vertices around each ring.
N_STATIONS = 30
N_AROUND = 16
N_FIN = 7  # stations along each fin
N_EYE = 10  # vertices of an eye disc


class FishPose(NamedTuple):
    """Where ``n`` fish are and how they are bent (world frame, mm).

    ``forward`` is the head's direction (unit), ``up`` the dorsal direction
    (unit, orthogonal to ``forward``); ``bend_c``, ``bend_s`` (rad) and
    ``bend_phase`` shape the centreline as in the module docstring.
    """

    mouth: np.ndarray  # (n, 3)
    forward: np.ndarray  # (n, 3)
    up: np.ndarray  # (n, 3)
    length_mm: np.ndarray  # (n,)
    bend_c: np.ndarray  # (n,)
    bend_s: np.ndarray  # (n,)
    bend_phase: np.ndarray  # (n,)
    height: np.ndarray  # (n,) body-depth factor (1 = the profile above)


class FishLook(NamedTuple):
    """Appearance of ``n`` fish: linear-light albedos (0..1) and opacities."""

    dorsal: np.ndarray  # (n, 3) RGB
    flank: np.ndarray  # (n, 3)
    belly: np.ndarray  # (n, 3)
    stripe: np.ndarray  # (n,) darkening of the mid-lateral stripe, 0..1
    fin: np.ndarray  # (n, 3) fin tint
    fin_margin: np.ndarray  # (n, 3) colour of the caudal/dorsal/anal fin margins
    fin_alpha: np.ndarray  # (n,) opacity of dorsal/anal/pelvic fins
    caudal_alpha: np.ndarray  # (n,) opacity of the caudal fin membrane (partly transparent)
    body_alpha: np.ndarray  # (n,) opacity of the body (small fish are translucent)
    silver: np.ndarray  # (n,) specular strength of the flanks
    pattern_seed: np.ndarray  # (n,) seed of the scale/mottle pattern


def lateral_axis(forward: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Unit vector ``up x forward`` (the fish's left side)."""
    return cross(up, forward)


def centreline(pose: FishPose, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points ``(n, m, 3)`` and in-plane side normals ``(n, m, 3)`` at arc fractions ``s (m,)``.

    The side normal is the unit vector in the lateral plane orthogonal to the
    tangent; it equals ``lateral`` on a straight fish.
    """
    grid = np.linspace(0.0, 1.0, 65)
    theta = _theta(pose, grid)
    lateral = lateral_axis(pose.forward, pose.up)
    back = -pose.forward
    # Tangent in the (back, lateral) basis; cumulative trapezoid integral.
    cos_t, sin_t = np.cos(theta), np.sin(theta)
    step = np.diff(grid)[None, :]
    along = np.concatenate([np.zeros((len(theta), 1)), np.cumsum(0.5 * (cos_t[:, 1:] + cos_t[:, :-1]) * step, 1)], 1)
    side = np.concatenate([np.zeros((len(theta), 1)), np.cumsum(0.5 * (sin_t[:, 1:] + sin_t[:, :-1]) * step, 1)], 1)
    s = np.asarray(s, float)
    along_s = np.stack([np.interp(s, grid, row) for row in along])
    side_s = np.stack([np.interp(s, grid, row) for row in side])
    theta_s = _theta(pose, s)
    L = pose.length_mm[:, None, None]
    points = pose.mouth[:, None, :] + L * (along_s[..., None] * back[:, None, :] + side_s[..., None] * lateral[:, None, :])
    normal = -np.sin(theta_s)[..., None] * back[:, None, :] + np.cos(theta_s)[..., None] * lateral[:, None, :]
    return points, normal


def _theta(pose: FishPose, s: np.ndarray) -> np.ndarray:
    s = np.asarray(s, float)[None, :]
    return pose.bend_c[:, None] * s + pose.bend_s[:, None] * s * np.sin(2 * np.pi * (s - pose.bend_phase[:, None]))


def keypoints(pose: FishPose, viewer=None) -> np.ndarray:
    """``(n, 5, 3)`` keypoints in DESIGN order (mouth, eye, dorsal_fin, ventral_fin, caudal_fin).

    The eye is the centre of the eye disc on the flank that faces ``viewer``
    (a world point, e.g. the middle of the two cameras), as an annotator
    clicks it; without ``viewer`` it is on the midline.
    """
    along = np.array([BODY_FRACTIONS[k][0] for k in KEYPOINTS])
    back = np.array([BODY_FRACTIONS[k][1] for k in KEYPOINTS])
    points, _ = centreline(pose, along)
    points = points + back[None, :, None] * pose.length_mm[:, None, None] * pose.up[:, None, :]
    if viewer is not None:
        centres = eye_centres(pose)
        facing = np.sum((np.asarray(viewer, float) - centres[0]) * (centres[0] - centres[1]), axis=-1) > 0
        points[:, KEYPOINTS.index("eye")] = np.where(facing[:, None], centres[0], centres[1])
    return points


def eye_centres(pose: FishPose) -> np.ndarray:
    """``(2, n, 3)`` centres of the left-side and right-side eye discs (on the body surface)."""
    centre, side = centreline(pose, np.array([EYE_S]))
    upper, _, width = _profile(np.array([EYE_S]), pose.height)
    depth = width[:, 0] * np.sqrt(np.clip(1 - (EYE_UP / upper[:, 0]) ** 2, 0.05, 1))
    base = centre[:, 0] + pose.length_mm[:, None] * EYE_UP * pose.up
    offset = pose.length_mm[:, None] * depth[:, None] * side[:, 0]
    return np.stack([base + offset, base - offset])


def chord_length(pose: FishPose) -> np.ndarray:
    """Mouth -> caudal-fin distance (mm): the length fishnb measures (shorter than ``L`` when bent)."""
    return fish_length(keypoints(pose))


class FishMesh(NamedTuple):
    """Vertices of ``n`` fish and the index layout shared by all of them.

    ``vertices (n, V, 3)``; ``body_quads (Qb, 4)`` index rings; ``fin_quads
    (Qf, 4)`` index fin membranes; ``eyes (2, N_EYE)`` index the two eye discs
    (pupils are the inner halves, see :func:`eye_pupil`).  Per-quad
    attributes: ``body_angle (Qb,)`` (0 = dorsal, pi = belly) and ``body_s
    (Qb,)``; ``fin_kind (Qf,)`` (0 caudal, 1 dorsal, 2 anal, 3 pelvic) and
    ``fin_edge (Qf,)`` (1 for margin quads).
    """

    vertices: np.ndarray
    body_quads: np.ndarray
    body_angle: np.ndarray
    body_s: np.ndarray
    fin_quads: np.ndarray
    fin_kind: np.ndarray
    fin_edge: np.ndarray
    eyes: np.ndarray


def _profile(s: np.ndarray, height: np.ndarray):
    upper = np.interp(s, PROFILE_S, PROFILE_UPPER)[None, :] * height[:, None]
    lower = np.interp(s, PROFILE_S, PROFILE_LOWER)[None, :] * height[:, None]
    width = np.interp(s, PROFILE_S, PROFILE_WIDTH)[None, :] * np.ones_like(height)[:, None]
    return upper, lower, width


def _grid_quads(rows: int, cols: int, offset: int, wrap: bool) -> np.ndarray:
    """Quads of a ``rows x cols`` vertex grid (row-major from ``offset``); ``wrap`` closes each row."""
    quads = []
    for r in range(rows - 1):
        for c in range(cols if wrap else cols - 1):
            c1 = (c + 1) % cols
            quads.append([r * cols + c, (r + 1) * cols + c, (r + 1) * cols + c1, r * cols + c1])
    return np.asarray(quads, int) + offset


# Fins: (kind, s range, base side (+1 top / -1 bottom / 0 centred), extent at the start and the end of the range).
_FINS = (
    (1, (0.57, 0.71), +1, (0.060, 0.022)),  # dorsal, set far back as in Oryzias
    (2, (0.45, 0.79), -1, (0.050, 0.030)),  # long anal fin
    (3, (0.39, 0.46), -1, (0.038, 0.020)),  # pelvic (ventral) fin
)


def random_height(rng: np.random.Generator, length_mm: np.ndarray) -> np.ndarray:
    """Body-depth factors: individual variation, larger fish a little deeper-bodied."""
    return rng.uniform(0.85, 1.15, len(length_mm)) * (1 + 0.1 * np.clip((np.asarray(length_mm) - 40) / 40, -1, 1))


def fish_mesh(pose: FishPose) -> FishMesh:
    """The mesh of ``n`` fish; vertices in the world frame (mm)."""
    n = len(pose.length_mm)
    L = pose.length_mm[:, None, None]
    up = pose.up[:, None, :]
    # Body rings, denser at the head where the outline curves fastest.
    s_body = BODY_END * np.linspace(0.0, 1.0, N_STATIONS) ** 1.35
    centre, side = centreline(pose, s_body)
    upper, lower, width = _profile(s_body, pose.height)
    phi = np.linspace(0.0, 2 * np.pi, N_AROUND, endpoint=False)
    cos_p, sin_p = np.cos(phi), np.sin(phi)
    half_h = np.where(cos_p[None, None, :] >= 0, upper[..., None], lower[..., None])
    rings = (
        centre[:, :, None, :]
        + L[:, :, None] * (half_h * cos_p)[..., None] * up[:, :, None, :]
        + L[:, :, None] * (width[..., None] * sin_p)[..., None] * side[:, :, None, :]
    )
    vertices = [rings.reshape(n, -1, 3)]
    body_quads = _grid_quads(N_STATIONS, N_AROUND, 0, wrap=True)
    mid_phi = np.tile(phi + np.pi / N_AROUND, N_STATIONS - 1)
    mid_s = np.repeat(0.5 * (s_body[1:] + s_body[:-1]), N_AROUND)
    offset = N_STATIONS * N_AROUND

    fin_quads, fin_kind, fin_edge = [], [], []
    # Caudal fin: a fan from the peduncle to the tip, N_FIN stations x 5 rows.
    s_fin = np.linspace(BODY_END, 1.0, N_FIN)
    c_fin, _ = centreline(pose, s_fin)
    spread = np.interp(s_fin, [BODY_END, 1.0], [0.033, 0.115])[None, :] * pose.height[:, None]
    # A slightly rounded rear edge: the outer rays end a little before the tip.
    rows = np.linspace(-1.0, 1.0, 5)
    pull = 0.02 * rows**2
    s_rows = np.clip(s_fin[None, :, None] - pull[None, None, :] * (s_fin[None, :, None] - BODY_END) / (1 - BODY_END), 0, 1)
    c_rows, _ = centreline(pose, s_rows[0].ravel())
    c_rows = c_rows.reshape(n, N_FIN, 5, 3)
    caudal = c_rows + L[:, :, None] * (spread[..., None] * rows)[..., None] * up[:, :, None, :]
    vertices.append(caudal.reshape(n, -1, 3))
    q = _grid_quads(N_FIN, 5, offset, wrap=False)
    fin_quads.append(q)
    fin_kind += [0] * len(q)
    # Margin quads: the outer rows (upper and lower lobes).
    fin_edge += [1 if c in (0, 3) else 0 for _ in range(N_FIN - 1) for c in range(4)]
    offset += N_FIN * 5
    for kind, (s0, s1), base_side, (e0, e1) in _FINS:
        s_f = np.linspace(s0, s1, N_FIN)
        c_f, _ = centreline(pose, s_f)
        up_h, low_h, _ = _profile(s_f, pose.height)
        base = (up_h if base_side > 0 else -low_h) * 0.92
        # A rounded outline: rays rise from the front, are longest before the middle, shorten to the back.
        u = np.linspace(0.0, 1.0, N_FIN)
        rounded = (e0 * (1 - u) + e1 * u) * (0.3 + 0.7 * np.sin(np.pi * (0.1 + 0.85 * u)) ** 0.5)
        extent = rounded[None, :] * base_side * np.ones((n, 1))
        inner = c_f + L * base[..., None] * up
        outer = c_f + L * (base + extent)[..., None] * up
        fin = np.stack([inner, outer], axis=2)  # (n, N_FIN, 2, 3)
        vertices.append(fin.reshape(n, -1, 3))
        q = _grid_quads(N_FIN, 2, offset, wrap=False)
        fin_quads.append(q)
        fin_kind += [kind] * len(q)
        fin_edge += [1] * len(q) if kind != 3 else [0] * len(q)
        offset += N_FIN * 2
    # Eyes: discs on both flanks, facing sideways and a little forwards and up.
    _, eye_side = centreline(pose, np.array([EYE_S]))
    eye_side = eye_side[:, 0]
    angles = np.linspace(0, 2 * np.pi, N_EYE, endpoint=False)
    eyes = []
    for sign, centre_e in zip((+1, -1), eye_centres(pose)):
        normal = sign * eye_side + 0.25 * pose.forward + 0.2 * pose.up
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        a_axis = cross(normal, pose.up)
        a_axis /= np.linalg.norm(a_axis, axis=1, keepdims=True)
        b_axis = cross(normal, a_axis)
        r = EYE_RADIUS * pose.length_mm[:, None, None]
        disc = centre_e[:, None, :] + r * (np.cos(angles)[None, :, None] * a_axis[:, None, :] + np.sin(angles)[None, :, None] * b_axis[:, None, :])
        vertices.append(disc)
        eyes.append(np.arange(offset, offset + N_EYE))
        offset += N_EYE
    return FishMesh(
        vertices=np.concatenate(vertices, axis=1),
        body_quads=body_quads,
        body_angle=np.mod(mid_phi, 2 * np.pi),
        body_s=mid_s,
        fin_quads=np.concatenate(fin_quads),
        fin_kind=np.asarray(fin_kind),
        fin_edge=np.asarray(fin_edge),
        eyes=np.stack(eyes),
    )


def random_look(rng: np.random.Generator, length_mm: np.ndarray) -> FishLook:
    """Colour morphs of Sulawesi ricefish: translucent olive, bronze, bluish, pale and dark fish, fins with soft margins."""
    n = len(length_mm)
    morphs = np.array(
        [
            # dorsal, flank, belly (linear RGB)
            [[0.06, 0.07, 0.04], [0.17, 0.18, 0.12], [0.42, 0.42, 0.38]],  # olive
            [[0.08, 0.06, 0.03], [0.22, 0.17, 0.10], [0.46, 0.41, 0.33]],  # bronze
            [[0.03, 0.05, 0.08], [0.10, 0.15, 0.21], [0.38, 0.42, 0.46]],  # bluish (woworae-like)
            [[0.12, 0.12, 0.10], [0.27, 0.27, 0.24], [0.52, 0.52, 0.49]],  # pale, translucent
            [[0.03, 0.03, 0.03], [0.08, 0.08, 0.07], [0.25, 0.25, 0.24]],  # dark
        ]
    )
    pick = rng.choice(len(morphs), n, p=[0.3, 0.2, 0.2, 0.2, 0.1])
    # Brightness varies a lot between fish, hue only a little.
    jitter = rng.lognormal(0.0, 0.05, (n, 1, 3)) * rng.lognormal(0.0, 0.3, (n, 1, 1))
    colours = np.clip(morphs[pick] * jitter, 0.01, 0.9)
    margins = np.array([[0.55, 0.42, 0.10], [0.55, 0.22, 0.08], [0.22, 0.32, 0.50], [0.40, 0.40, 0.36]])
    small = np.clip((40.0 - length_mm) / 25.0, 0.0, 1.0)
    return FishLook(
        dorsal=colours[:, 0],
        flank=colours[:, 1],
        belly=colours[:, 2],
        stripe=rng.uniform(0.2, 0.7, n),
        fin=np.clip(colours[:, 1] * rng.uniform(0.9, 1.5, (n, 1)), 0, 1),
        fin_margin=margins[rng.choice(len(margins), n, p=[0.4, 0.2, 0.15, 0.25])],
        fin_alpha=rng.uniform(0.2, 0.55, n),
        caudal_alpha=rng.uniform(0.15, 0.5, n),
        body_alpha=np.clip(rng.uniform(0.8, 0.97, n) - 0.25 * small * rng.uniform(0.3, 1.0, n), 0.55, 1.0),
        silver=rng.uniform(0.0, 0.3, n),
        pattern_seed=rng.integers(0, 2**31, n),
    )
