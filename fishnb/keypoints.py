"""Keypoint names and the fish-length definition shared by every stage."""

KEYPOINTS = ("mouth", "eye", "dorsal_fin", "ventral_fin", "caudal_fin")
LENGTH_FROM, LENGTH_TO = "mouth", "caudal_fin"
QUALITY_CLASSES = ("low", "medium", "high")
# Left-right flip of a side view swaps nothing: the five points lie on the
# fish's midline or its one visible side.
FLIP_IDX = (0, 1, 2, 3, 4)
# OKS sigmas of the training loss (ultralytics' ``kpt_oks_sigmas``).  The loss of
# a keypoint is 1 - exp(-d^2 / (8 sigma^2 A)) with A the box area; ultralytics'
# default sigma 1/5 makes it flat (gradient ~0) beyond a third of the length of
# a horizontal fish (A ~ L^2 / 4), so a keypoint that settled on the wrong end
# of the fish is never pulled back: the mouth-caudal swap of the first shipped
# model.  With 0.5 the loss still rises at d = L (exponent 2 there).
KEYPOINT_OKS_SIGMAS = (0.5, 0.5, 0.5, 0.5, 0.5)
