"""Keypoint names and the fish-length definition shared by every stage."""

KEYPOINTS = ("mouth", "eye", "dorsal_fin", "ventral_fin", "caudal_fin")
LENGTH_FROM, LENGTH_TO = "mouth", "caudal_fin"
QUALITY_CLASSES = ("low", "medium", "high")
# Left-right flip of a side view swaps nothing: the five points lie on the
# fish's midline or its one visible side.
FLIP_IDX = (0, 1, 2, 3, 4)
