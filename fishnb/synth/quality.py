"""The quality label of a fish in one image, from what the renderer knows.

The paper's annotators label a fish ``high`` when all five keypoints are
clearly visible, ``medium`` when some are not visible, and ``low`` when the
keypoints are mostly hard to recognise (motion blur, low contrast, hidden).
fishnb turns that into a rule on measured quantities of the rendered fish:

- ``visible``: keypoints inside the image, not hidden by a nearer fish or
  plant, not hidden by the fish's own body (head-on, tail-on, from above or
  below);
- ``contrast``: RMS luminance difference between the fish's visible pixels
  and the mean of a ring of background around it, over 255;
- ``smear``: ``sqrt(blur^2 + (2 defocus)^2)`` px (motion blur length during
  the exposure, defocus sigma) relative to the fish's length in the image;
- ``length_px``: mouth -> caudal-fin distance in the image;
- ``hidden``: share of the fish's area outside the image or covered.

``low`` when any of: at most 2 visible keypoints, contrast below
``CONTRAST_LOW``, smear above ``SMEAR_LOW``, ``length_px`` below
``LENGTH_LOW_PX``, hidden above ``HIDDEN_LOW``.  ``high`` when all of: 5
visible keypoints, contrast at least ``CONTRAST_HIGH``, smear at most
``SMEAR_HIGH``, ``length_px`` at least ``LENGTH_HIGH_PX``, hidden at most
``HIDDEN_HIGH``.  ``medium`` otherwise.  Pixel thresholds are for a
2448-px-wide image and scale with the width.
"""

import numpy as np

CONTRAST_LOW, CONTRAST_HIGH = 0.035, 0.07
SMEAR_LOW, SMEAR_HIGH = 0.25, 0.05
LENGTH_LOW_PX, LENGTH_HIGH_PX = 16.0, 40.0
HIDDEN_LOW, HIDDEN_HIGH = 0.6, 0.1
REFERENCE_WIDTH_PX = 2448


def smear_px(blur_px, defocus_px) -> np.ndarray:
    """Combined smear of motion blur (length) and defocus (Gaussian sigma), px."""
    return np.sqrt(np.asarray(blur_px, float) ** 2 + (2.0 * np.asarray(defocus_px, float)) ** 2)


def quality_class(visible_count, contrast, blur_px, defocus_px, length_px, hidden, image_width_px=REFERENCE_WIDTH_PX) -> np.ndarray:
    """Quality index (0 low, 1 medium, 2 high) per fish; arguments broadcast."""
    scale = image_width_px / REFERENCE_WIDTH_PX
    visible_count = np.asarray(visible_count)
    length_px = np.asarray(length_px, float) / scale
    relative = smear_px(blur_px, defocus_px) / scale / np.maximum(length_px, 1.0)
    contrast, hidden = np.asarray(contrast, float), np.asarray(hidden, float)
    low = (visible_count <= 2) | (contrast < CONTRAST_LOW) | (relative > SMEAR_LOW) | (length_px < LENGTH_LOW_PX) | (hidden > HIDDEN_LOW)
    high = (visible_count == 5) & (contrast >= CONTRAST_HIGH) & (relative <= SMEAR_HIGH) & (length_px >= LENGTH_HIGH_PX) & (hidden <= HIDDEN_HIGH)
    return np.where(low, 0, np.where(high, 2, 1))
