"""Letterboxing: fit an image into the square network input and map pixels back.

The network sees the image scaled by ``gain = min(S / h, S / w)`` (each side
rounded to whole pixels), centred in an ``S x S`` canvas padded with grey 114,
exactly as ultralytics' ``LetterBox(auto=False, center=True)`` does, so a model
trained with ultralytics sees at inference what it saw in validation.

For a model with a dynamic input size the canvas may instead be the smallest
multiple of the stride around the resized image (``stride=32``), as
ultralytics' predictor letterboxes for such models.

Coordinates.  The network and YOLO labels measure positions from the top-left
*corner* of the image (``x = 0`` is the left edge of the first pixel); fishnb
measures from the *centre* of the top-left pixel (DESIGN.md).  Resizing scales
corner coordinates exactly (``x_input = gain_x * x_image + pad_x``, with
OpenCV's pixel-centre-aligned bilinear resize), so

    u_px = (x_input - pad_x) / gain_x - 0.5.
"""

from dataclasses import dataclass

import cv2
import numpy as np

PAD_VALUE = 114
# Corner convention (network, YOLO labels) minus fishnb's centre convention.
CORNER_OFFSET_PX = 0.5


@dataclass(frozen=True)
class Letterbox:
    """How one image sits in the network input: per-axis gain and padding, both sizes."""

    gain_x: float
    gain_y: float
    pad_x: int
    pad_y: int
    image_size: tuple[int, int]  # (width, height) of the original image
    input_size: tuple[int, int]  # (width, height) of the network input

    @classmethod
    def fit(cls, image_size: tuple[int, int], input_size: tuple[int, int], stride: int | None = None) -> "Letterbox":
        """The letterbox of an image of ``(width, height)`` into an input of ``(width, height)``.

        With ``stride`` the canvas shrinks to the smallest multiple of ``stride``
        around the resized image (ultralytics' ``auto`` letterbox, which its
        predictor uses for models with a dynamic input size): the same scale,
        fewer padded pixels to compute.
        """
        width, height = image_size
        gain = min(input_size[0] / width, input_size[1] / height)
        new_width, new_height = max(round(width * gain), 1), max(round(height * gain), 1)
        if stride:
            input_size = (new_width + (input_size[0] - new_width) % stride, new_height + (input_size[1] - new_height) % stride)
        # Ultralytics splits odd padding with round(d - 0.1): the extra pixel goes right/bottom.
        pad_x = round((input_size[0] - new_width) / 2 - 0.1)
        pad_y = round((input_size[1] - new_height) / 2 - 0.1)
        return cls(new_width / width, new_height / height, pad_x, pad_y, (width, height), tuple(input_size))

    @property
    def resized_size(self) -> tuple[int, int]:
        return round(self.image_size[0] * self.gain_x), round(self.image_size[1] * self.gain_y)

    def apply(self, image: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """The ``(H_in, W_in, 3)`` uint8 network image of an ``(h, w, 3)`` image (channel order kept).

        The image is resized once, straight into its place in the canvas
        (``out``, a buffer of that shape to fill and return, or a new one);
        only the padding around it is painted grey.
        """
        canvas = out if out is not None else np.empty((self.input_size[1], self.input_size[0], 3), dtype=np.uint8)
        width, height = self.resized_size
        x0, y0, x1, y1 = self.pad_x, self.pad_y, self.pad_x + width, self.pad_y + height
        inner = canvas[y0:y1, x0:x1]
        if (image.shape[1], image.shape[0]) == (width, height):
            inner[...] = image
        else:
            cv2.resize(image, (width, height), dst=inner, interpolation=cv2.INTER_LINEAR)
        canvas[:y0] = canvas[y1:] = PAD_VALUE
        canvas[y0:y1, :x0] = canvas[y0:y1, x1:] = PAD_VALUE
        return canvas

    def to_image_px(self, xy_input: np.ndarray) -> np.ndarray:
        """Network-input corner coordinates ``(..., 2)`` -> original-image pixels (fishnb's centre convention)."""
        xy = np.asarray(xy_input, dtype=np.float64)
        u = (xy[..., 0] - self.pad_x) / self.gain_x - CORNER_OFFSET_PX
        v = (xy[..., 1] - self.pad_y) / self.gain_y - CORNER_OFFSET_PX
        return np.stack([u, v], axis=-1)

    def to_input(self, uv_px: np.ndarray) -> np.ndarray:
        """Original-image pixels ``(..., 2)`` (centre convention) -> network-input corner coordinates."""
        uv = np.asarray(uv_px, dtype=np.float64)
        x = (uv[..., 0] + CORNER_OFFSET_PX) * self.gain_x + self.pad_x
        y = (uv[..., 1] + CORNER_OFFSET_PX) * self.gain_y + self.pad_y
        return np.stack([x, y], axis=-1)


def fit_batch(image_sizes: list[tuple[int, int]], input_size: tuple[int, int], stride: int | None = None) -> list[Letterbox]:
    """Letterboxes for a batch: the stride-multiple rectangle when ``stride`` is given and all images share one size."""
    stride = stride if len(set(image_sizes)) == 1 else None
    return [Letterbox.fit(size, input_size, stride) for size in image_sizes]


# uint8 -> float32 in [0, 1] as a table: v / 255 rounded once, the value the division gives.
_UNIT_SCALE = np.arange(256, dtype=np.float32) / np.float32(255)


def fill_blob(blob: np.ndarray, image_bgr: np.ndarray) -> None:
    """Write one ``(H, W, 3)`` uint8 BGR image into ``blob (3, H, W)`` as RGB float32 in [0, 1] (one table look-up per channel)."""
    for channel, plane in enumerate(cv2.split(image_bgr)):
        cv2.LUT(plane, _UNIT_SCALE, dst=blob[2 - channel])


def to_blob(images_bgr: list[np.ndarray] | np.ndarray) -> np.ndarray:
    """The network input ``(B, 3, H, W)``: RGB float32 in [0, 1], from letterboxed ``(H, W, 3)`` uint8 BGR images
    (a list, or a ``(B, H, W, 3)`` array, which may be empty)."""
    height, width = images_bgr.shape[1:3] if isinstance(images_bgr, np.ndarray) else images_bgr[0].shape[:2]
    blob = np.empty((len(images_bgr), 3, height, width), dtype=np.float32)
    for index, image in enumerate(images_bgr):
        fill_blob(blob[index], image)
    return blob


def letterbox_blob(images_bgr: list[np.ndarray], letterboxes: list[Letterbox]) -> np.ndarray:
    """:func:`to_blob` of the images letterboxed by ``letterboxes`` (one input size), through one reused canvas."""
    width, height = letterboxes[0].input_size
    canvas = np.empty((height, width, 3), dtype=np.uint8)
    blob = np.empty((len(images_bgr), 3, height, width), dtype=np.float32)
    for index, (box, image) in enumerate(zip(letterboxes, images_bgr)):
        fill_blob(blob[index], box.apply(image, canvas))
    return blob
