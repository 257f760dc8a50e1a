"""Where the five keypoints sit on a fish, and random fish placed in a tank.

Body coordinates: the mouth at the origin, the body axis along ``-forward``
(the caudal fin at ``-L forward``), ``up`` towards the back.  Fractions are
of the length L (mouth -> caudal fin) of a slender ricefish-like body.
"""

import numpy as np
import pandas as pd

from fishnb.keypoints import KEYPOINTS

# (along the body, towards the back) as fractions of the length.
BODY_FRACTIONS = {
    "mouth": (0.0, 0.0),
    "eye": (0.075, 0.022),
    "dorsal_fin": (0.62, 0.09),
    "ventral_fin": (0.42, -0.08),
    "caudal_fin": (1.0, 0.0),
}


def fish_keypoints(mouth, forward, up, length_mm) -> np.ndarray:
    """``(..., 5, 3)`` keypoints of straight fish (``forward`` and ``up`` unit and orthogonal)."""
    mouth, forward, up = (np.asarray(a, float)[..., None, :] for a in (mouth, forward, up))
    along = np.array([BODY_FRACTIONS[k][0] for k in KEYPOINTS])[:, None]
    back = np.array([BODY_FRACTIONS[k][1] for k in KEYPOINTS])[:, None]
    length = np.asarray(length_mm, float)[..., None, None]
    return mouth - along * length * forward + back * length * up


def random_directions(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Uniform swimming directions and an ``up`` vector tilted at most 30 degrees from world ``-y``."""
    forward = rng.normal(size=(n, 3))
    forward /= np.linalg.norm(forward, axis=1, keepdims=True)
    up = np.array([0.0, -1.0, 0.0]) + rng.uniform(-0.5, 0.5, (n, 3))
    up -= np.sum(up * forward, axis=1, keepdims=True) * forward
    norm = np.linalg.norm(up, axis=1, keepdims=True)
    up = np.where(norm > 1e-6, up / np.maximum(norm, 1e-12), np.cross(forward, [1.0, 0.0, 0.0]))
    return forward, up / np.linalg.norm(up, axis=1, keepdims=True)


def random_fish_in_view(rig, rng: np.random.Generator, n: int, length_mm=(15.0, 80.0), depth_mm=(40.0, 400.0), margin_px: float = 20.0):
    """``n`` straight fish whose keypoints all project inside both images.

    Returns ``(points (n, 5, 3), lengths (n,))``; the mouth lies ``depth_mm``
    behind the water-side glass surface (along the normal).  Candidates are
    drawn in batches and kept when every keypoint is visible in both views.
    """
    normal = np.asarray(rig.port_left.normal) if rig.port_left is not None else np.array([0.0, 0.0, 1.0])
    glass = float(rig.port_left.distance + rig.port_left.thickness) if rig.port_left is not None else 0.0
    kept_points, kept_lengths = [], []
    while sum(len(p) for p in kept_points) < n:
        m = 4 * n
        lengths = rng.uniform(*length_mm, m)
        forward, up = random_directions(rng, m)
        depth = rng.uniform(*depth_mm, m)
        # Spread laterally over the field of view at that depth (about +-0.6 z).
        lateral = rng.uniform(-0.6, 0.6, (m, 2)) * (depth + glass)[:, None]
        mouth = np.stack([lateral[:, 0] + rig.baseline_mm / 2, lateral[:, 1], np.zeros(m)], 1) + (glass + depth)[:, None] * normal
        points = fish_keypoints(mouth, forward, up, lengths)
        uv_left, uv_right, ok_left, ok_right = (np.asarray(a) for a in rig.project(points))
        inside = ok_left & ok_right
        for uv, camera in ((uv_left, rig.left), (uv_right, rig.right)):
            w, h = camera.size
            inside &= (uv[..., 0] > margin_px) & (uv[..., 0] < w - 1 - margin_px)
            inside &= (uv[..., 1] > margin_px) & (uv[..., 1] < h - 1 - margin_px)
        keep = inside.all(axis=1)
        kept_points.append(points[keep])
        kept_lengths.append(lengths[keep])
    return np.concatenate(kept_points)[:n], np.concatenate(kept_lengths)[:n]


def keypoint_table(rig, points: np.ndarray, fish_ids=None) -> pd.DataFrame:
    """The stereo keypoint CSV table (``fish,keypoint,u_left,v_left,u_right,v_right``) of 3D keypoints."""
    uv_left, uv_right, _, _ = (np.asarray(a) for a in rig.project(points))
    n = points.shape[0]
    fish_ids = [f"fish{i:03d}" for i in range(n)] if fish_ids is None else list(fish_ids)
    return pd.DataFrame(
        {
            "fish": np.repeat(fish_ids, len(KEYPOINTS)),
            "keypoint": np.tile(KEYPOINTS, n),
            "u_left": uv_left[..., 0].ravel(),
            "v_left": uv_left[..., 1].ravel(),
            "u_right": uv_right[..., 0].ravel(),
            "v_right": uv_right[..., 1].ravel(),
        }
    )


KEYPOINT_SAMPLE_FILES = ("rig.json", "keypoints.csv", "lengths_true.csv")
SAMPLE_NOISE_PX = 0.0  # the demo's keypoints are exact unless asked otherwise


def write_keypoint_sample(out, rig, n_fish: int = 12, seed: int = 0, noise_px: float = SAMPLE_NOISE_PX) -> pd.DataFrame:
    """The ``fishnb lengths`` demo: ``out/rig.json``, ``out/keypoints.csv`` and ``out/lengths_true.csv``.

    ``n_fish`` straight fish fully in view of both cameras, their exact
    keypoint pixels plus Gaussian noise of ``noise_px``; the true lengths
    (mouth -> caudal fin, mm) go to ``lengths_true.csv``.  Returns the truth.
    """
    from pathlib import Path

    from fishnb.output import write_table
    from fishnb.formats.rig_file import save_rig

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng([seed, 4])
    points, lengths = random_fish_in_view(rig, rng, n_fish)
    table = keypoint_table(rig, points)
    pixels = ["u_left", "v_left", "u_right", "v_right"]
    table[pixels] = (table[pixels] + rng.normal(0.0, noise_px, (len(table), 4))).round(4)
    truth = pd.DataFrame({"fish": table["fish"].unique(), "length_mm": np.round(lengths, 4)})
    rig_name, keypoints_name, truth_name = KEYPOINT_SAMPLE_FILES
    save_rig(rig, out / rig_name)
    write_table(table, out / keypoints_name)
    write_table(truth, out / truth_name)
    return truth
