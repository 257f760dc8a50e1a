"""YOLO-pose label files, their quality sidecars and the ultralytics dataset yaml.

One line per fish (written by :func:`fishnb.formats.yolo.label_line`): ``0 cx cy w h`` then ``x y v`` for the five keypoints
(DESIGN order), all normalised by the image size with ultralytics' pixel
convention (0 = the left edge of the image): ``x = (u + 0.5) / width`` for a
fishnb pixel ``u`` (0 = the centre of the first pixel).  ``v`` is 2 for a
visible keypoint, 1 for one inside the image but hidden (occluded or behind
the body; its position is still the true one) and 0, with ``x = y = 0``, for
one outside the image.  Exactly 5 + 5 x 3 = 20 columns, as ultralytics'
``verify_image_label`` demands for ``kpt_shape [5, 3]`` (it rejects a label
file with any other column count).

The quality label sits beside, in ``<pair>.quality`` (same folder, same line
order): ``quality fish`` per line, quality 0/1/2 = low/medium/high and the
fish id of ``truth.csv``.
"""

from pathlib import Path

import numpy as np

from fishnb.errors import FishnbInputError
from fishnb.keypoints import FLIP_IDX, KEYPOINT_OKS_SIGMAS, KEYPOINTS, QUALITY_CLASSES
from fishnb.output import write_text

N_COLUMNS = 5 + 3 * len(KEYPOINTS)


def write_labels(path: Path, lines: list[str], qualities: list[tuple[int, str]]) -> None:
    """Write ``<pair>.txt`` and its ``<pair>.quality`` sidecar."""
    write_text(path, "".join(line + "\n" for line in lines))
    write_text(path.with_suffix(".quality"), "".join(f"{q} {fish}\n" for q, fish in qualities))


def read_labels(path: str | Path, size) -> dict:
    """Read a label file and its sidecar back into pixels: ``box (n, 4)``, ``uv (n, 5, 2)``, ``state (n, 5)``, ``quality (n,)``, ``fish``."""
    path = Path(path)
    w, h = size
    rows = [line.split() for line in path.read_text().splitlines() if line.strip()]
    for number, row in enumerate(rows, 1):
        if len(row) != N_COLUMNS:
            raise FishnbInputError(f"{path}, line {number}: {len(row)} columns, a fishnb pose label has {N_COLUMNS}")
    values = np.asarray(rows, float).reshape(-1, N_COLUMNS)
    cx, cy, bw, bh = values[:, 1] * w - 0.5, values[:, 2] * h - 0.5, values[:, 3] * w, values[:, 4] * h
    keypoints = values[:, 5:].reshape(-1, len(KEYPOINTS), 3)
    uv = np.stack([keypoints[..., 0] * w - 0.5, keypoints[..., 1] * h - 0.5], axis=-1)
    state = keypoints[..., 2].astype(int)
    uv[state == 0] = np.nan
    sidecar = path.with_suffix(".quality")
    quality, fish = np.zeros(len(values), int) - 1, [""] * len(values)
    if sidecar.is_file():
        pairs = [line.split() for line in sidecar.read_text().splitlines() if line.strip()]
        if len(pairs) != len(values):
            raise FishnbInputError(f"{sidecar}: {len(pairs)} lines but {path.name} has {len(values)}; they must pair line by line")
        quality = np.array([int(q) for q, _ in pairs])
        fish = [f for _, f in pairs]
    box = np.stack([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2], axis=1)
    return {"box": box, "uv": uv, "state": state, "quality": quality, "fish": fish}


def dataset_yaml(scene: str, seed: int) -> str:
    """The ultralytics dataset yaml; ``path: ''`` makes ultralytics resolve the folders next to the yaml."""
    names = ", ".join(KEYPOINTS)
    return (
        f"# fishnb synthetic aquarium, scene {scene}, seed {seed}: an ultralytics pose dataset.\n"
        "# Both cameras' images train; generate a second folder (another seed) for a held-out set.\n"
        "path: ''  # empty: the folder of this file\n"
        "train: [images/left, images/right]\n"
        "val: [images/left, images/right]\n"
        f"kpt_shape: [{len(KEYPOINTS)}, 3]\n"
        f"flip_idx: [{', '.join(str(i) for i in FLIP_IDX)}]\n"
        "# the loss's OKS sigmas (ultralytics' default 1/5 cannot pull a keypoint from the wrong end of a fish)\n"
        f"kpt_oks_sigmas: [{', '.join(str(s) for s in KEYPOINT_OKS_SIGMAS)}]\n"
        "names:\n"
        "  0: fish\n"
        "kpt_names:\n"
        f"  0: [{names}]\n"
        "# fishnb extension: per-fish quality in labels/<side>/<pair>.quality (line by line), classes:\n"
        f"quality_names: [{', '.join(QUALITY_CLASSES)}]\n"
    )
