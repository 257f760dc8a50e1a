"""The quality head: ultralytics' pose head plus a decoupled branch for low/medium/high.

Paper Sec. 3.1: per detection scale, two 3x3 convolutions with SiLU and a 1x1
convolution to three channels, trained with cross entropy.  The branch is
``cv5`` beside ultralytics' ``cv2`` (box), ``cv3`` (class) and ``cv4``
(keypoints); its logits are ``preds["quality"]`` ``(B, 3, anchors)`` in the raw
prediction dict.  In export mode the softmax probabilities are appended as the
last three output channels, ``(B, 4 + nc + 3 nk + 3, anchors)``; outside export
the decoded output stays that of a plain pose head, so ultralytics' predictor
and validator (which read the extra channels as keypoints) keep working.

A Pose subclass cannot be named in a model yaml (ultralytics' parser checks the
head class by identity), so :func:`attach_quality_head` builds it from a trained
standard pose head and swaps it in.
"""

import torch
from torch import nn
from ultralytics.nn.modules import Conv, Pose

from fishnb.keypoints import QUALITY_CLASSES

N_QUALITY = len(QUALITY_CLASSES)


class QualityPose(Pose):
    """``Pose`` with the quality branch ``cv5`` (one per scale, ``c5 = max(ch[0] // 4, 16)`` channels)."""

    def __init__(self, nc: int = 1, kpt_shape: tuple = (5, 3), reg_max: int = 16, end2end: bool = False, ch: tuple = ()):
        super().__init__(nc, kpt_shape, reg_max, end2end, ch)
        c5 = max(ch[0] // 4, 16)
        self.cv5 = nn.ModuleList(nn.Sequential(Conv(x, c5, 3), Conv(c5, c5, 3), nn.Conv2d(c5, N_QUALITY, 1)) for x in ch)

    @property
    def one2many(self):
        return {**super().one2many, "quality_head": self.cv5}

    @property
    def one2one(self):
        return {**super().one2one, "quality_head": None}

    def forward_head(self, x, box_head, cls_head, pose_head, quality_head=None) -> dict:
        preds = super().forward_head(x, box_head, cls_head, pose_head)
        if quality_head is not None:
            preds["quality"] = quality_logits(quality_head, x)
        return preds

    def _inference(self, x: dict) -> torch.Tensor:
        y = super()._inference(x)
        if self.export and "quality" in x:
            y = torch.cat([y, x["quality"].softmax(1)], dim=1)
        return y


def quality_logits(quality_head: nn.ModuleList, feats: list[torch.Tensor]) -> torch.Tensor:
    """``(B, 3, anchors)`` logits of the quality branch over the head's input feature maps (anchor order as ultralytics)."""
    bs = feats[0].shape[0]
    return torch.cat([branch(f).view(bs, N_QUALITY, -1) for branch, f in zip(quality_head, feats)], dim=2)


def attach_quality_head(pose_model) -> QualityPose:
    """Replace the last module of an ultralytics ``PoseModel`` by a :class:`QualityPose` with the same weights.

    The box, class and keypoint branches keep their trained weights (loaded
    non-strictly); the new ``cv5`` starts from ultralytics' default init.
    Returns the new head, already in place.
    """
    old = pose_model.model[-1]
    if isinstance(old, QualityPose):
        return old
    ch = [branch[0].conv.in_channels for branch in old.cv4]
    head = QualityPose(old.nc, tuple(old.kpt_shape), old.reg_max, getattr(old, "one2one_cv2", None) is not None, ch)
    missing, unexpected = head.load_state_dict(old.state_dict(), strict=False)
    if unexpected or any(not name.startswith("cv5.") for name in missing):
        raise RuntimeError(f"pose head and quality head disagree: missing {missing}, unexpected {unexpected}")
    for attribute in ("i", "f", "type", "stride", "np"):  # ultralytics' bookkeeping of the module graph
        if hasattr(old, attribute):
            setattr(head, attribute, getattr(old, attribute))
    head.to(next(old.parameters()).device).train(old.training)
    pose_model.model[-1] = head
    return head
