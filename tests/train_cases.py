"""A tiny fishnb dataset for training tests: bright ellipse "fish" with known keypoints and quality.

Written in the layout of ``fishnb synth`` with its label writer (YOLO-pose
labels and quality sidecars), small enough that one epoch of each training
stage takes seconds.
"""

from pathlib import Path

import cv2
import numpy as np

from fishnb.formats.yolo import label_line
from fishnb.keypoints import KEYPOINTS
from fishnb.synth.labels import write_labels

# Keypoints along the body axis (fraction of the length from the mouth) and across it (fraction of the half height).
BODY = {"mouth": (0.0, 0.0), "eye": (0.1, -0.2), "dorsal_fin": (0.6, -0.9), "ventral_fin": (0.45, 0.9), "caudal_fin": (1.0, 0.0)}


def draw_fish(image: np.ndarray, rng, quality: int) -> tuple[np.ndarray, np.ndarray]:
    """Draw one fish; returns its box ``(4,)`` and keypoints ``(5, 2)`` in pixels (centre convention)."""
    h, w = image.shape[:2]
    length = rng.uniform(0.15, 0.3) * w
    angle = rng.uniform(0, 2 * np.pi)
    axis = np.array([np.cos(angle), np.sin(angle)])
    normal = np.array([-axis[1], axis[0]])
    mouth = rng.uniform(0.1 * w, 0.9 * w), rng.uniform(0.1 * h, 0.9 * h)
    keypoints = np.array([mouth + a * length * axis + b * 0.15 * length * normal for a, b in (BODY[k] for k in KEYPOINTS)])
    keypoints = np.clip(keypoints, 2, [w - 3, h - 3])
    centre = keypoints[[0, 4]].mean(axis=0)
    colour = (230, 230, 230) if quality else (150, 150, 150)
    cv2.ellipse(image, tuple(int(c) for c in centre), (int(length / 2), int(0.15 * length)), np.degrees(angle), 0, 360, colour, -1, cv2.LINE_AA)
    cv2.circle(image, tuple(int(c) for c in keypoints[1]), max(int(0.04 * length), 1), (20, 20, 20), -1, cv2.LINE_AA)
    box = np.concatenate([keypoints.min(axis=0) - 2, keypoints.max(axis=0) + 2])
    return np.clip(box, -0.5, [w - 0.5, h - 0.5, w - 0.5, h - 0.5]), keypoints


def toy_dataset(root: Path, rng, pairs: int = 4, size=(320, 256), fish: int = 3) -> Path:
    """Write a dataset of ``pairs`` stereo pairs (both sides drawn independently); returns ``root``."""
    w, h = size
    for side in ("left", "right"):
        (root / "images" / side).mkdir(parents=True, exist_ok=True)
        (root / "labels" / side).mkdir(parents=True, exist_ok=True)
        for p in range(pairs):
            image = np.full((h, w, 3), 60, np.uint8)
            lines, qualities = [], []
            for f in range(fish):
                quality = int(rng.integers(0, 3))
                box, keypoints = draw_fish(image, rng, quality)
                lines.append(label_line(box, keypoints, np.full(len(KEYPOINTS), 2), size))
                qualities.append((quality, f"fish{f:03d}"))
            cv2.imwrite(str(root / "images" / side / f"pair{p:03d}.png"), image)
            write_labels(root / "labels" / side / f"pair{p:03d}.txt", lines, qualities)
    (root / "meta.json").write_text('{"scene": "toy", "seed": 0}\n')
    return root
