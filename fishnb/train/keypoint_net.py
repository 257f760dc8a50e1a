"""The network of the top-down keypoint stage [Kp]: one fish crop in, five keypoints with uncertainties out.

Input ``(B, 3, H, W)`` RGB in [0, 1], the fish's axis along the crop's width
(:mod:`fishnb.detect.topdown` cuts the crops).  A small residual encoder
(strides 2 to 16, a global-context vector added back at stride 16 so that
every position knows which end of the fish holds the head) and a two-level
decoder give one heatmap per keypoint at stride 4.  The keypoint is the
heatmap's expectation (soft-argmax, Nibali et al. 2018, DSNT): differentiable
and sub-pixel.  A head on the pooled encoder features gives, per keypoint,
the log scale of a Laplace distribution along each crop axis (trained with its
negative log-likelihood, as in Li et al. 2021, RLE) and a visibility logit,
and for the fish its quality class (the paper's low / medium / high, which
depend on blur, contrast and visible keypoints: things a full-resolution crop
shows better than the detector's 0.42x view).

Outputs (also the ONNX outputs, in this order): ``keypoints`` ``(B, 5, 2)``
in crop pixels (0 = centre of the first pixel), ``log_scale`` ``(B, 5, 2)``
(natural log of the Laplace scale in crop pixels), ``visible`` ``(B, 5)``
logits and ``quality`` ``(B, 3)`` logits.
"""

import torch
from torch import nn
from torch.nn import functional as F

from fishnb.keypoints import KEYPOINTS, QUALITY_CLASSES

N_KEYPOINTS, N_QUALITY = len(KEYPOINTS), len(QUALITY_CLASSES)


def conv_bn(c_in: int, c_out: int, stride: int = 1, groups: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, stride, 1, groups=groups, bias=False), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True))


class Block(nn.Module):
    """Basic residual block: two 3x3 convolutions (plain convolutions train several times faster than depthwise ones on a CPU)."""

    def __init__(self, c_in: int, c_out: int, stride: int = 1):
        super().__init__()
        self.body = nn.Sequential(conv_bn(c_in, c_out, stride), nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False), nn.BatchNorm2d(c_out))
        self.skip = stride == 1 and c_in == c_out

    def forward(self, x):
        y = self.body(x)
        return torch.relu(x + y if self.skip else y)


class KeypointNet(nn.Module):
    """Heatmap keypoints with soft-argmax decoding and Laplace scales (module docstring)."""

    def __init__(self, width: int = 16):
        super().__init__()
        c1, c2, c3, c4 = width, 2 * width, 4 * width, 6 * width
        self.stem = nn.Sequential(conv_bn(3, c1, 2), Block(c1, c1))  # stride 2
        self.stage2 = nn.Sequential(Block(c1, c2, 2), Block(c2, c2))  # 4
        self.stage3 = nn.Sequential(Block(c2, c3, 2), Block(c3, c3), Block(c3, c3))  # 8
        self.stage4 = nn.Sequential(Block(c3, c4, 2), Block(c4, c4), Block(c4, c4))  # 16
        self.context = nn.Sequential(nn.Linear(c4, c4), nn.ReLU(inplace=True))
        self.lateral3, self.lateral2 = nn.Conv2d(c3, c2, 1), nn.Conv2d(c2, c2, 1)
        self.top = nn.Conv2d(c4, c2, 1)
        self.smooth3, self.smooth2 = Block(c2, c2), Block(c2, c2)
        self.heatmap = nn.Conv2d(c2, N_KEYPOINTS, 1)
        self.scale = nn.Linear(c4, N_KEYPOINTS * 3)
        self.quality = nn.Sequential(nn.Linear(c4, c4), nn.ReLU(inplace=True), nn.Linear(c4, N_QUALITY))

    def forward(self, x):
        f1 = self.stem(x)
        f2 = self.stage2(f1)
        f3 = self.stage3(f2)
        f4 = self.stage4(f3)
        pooled = f4.mean(dim=(2, 3))
        f4 = f4 + self.context(pooled)[:, :, None, None]
        y = self.smooth3(self.lateral3(f3) + F.interpolate(self.top(f4), size=f3.shape[2:], mode="nearest"))
        y = self.smooth2(self.lateral2(f2) + F.interpolate(y, size=f2.shape[2:], mode="nearest"))
        logits = self.heatmap(y)  # (B, 5, H/4, W/4)
        keypoints = soft_argmax(logits, stride=x.shape[-1] // logits.shape[-1])
        extra = self.scale(pooled).view(-1, N_KEYPOINTS, 3)
        return keypoints, extra[..., :2], extra[..., 2], self.quality(pooled), logits


def soft_argmax(logits: torch.Tensor, stride: int) -> torch.Tensor:
    """``(B, K, 2)`` expected ``(x, y)`` in input pixels of ``(B, K, h, w)`` heatmap logits at ``stride``.

    Cell ``(i, j)`` of the heatmap covers input pixels ``stride * j ... stride * j + stride - 1``;
    its centre is ``stride * j + (stride - 1) / 2`` in the centre-of-first-pixel convention.
    """
    b, k, h, w = logits.shape
    probabilities = logits.flatten(2).softmax(-1).view(b, k, h, w)
    xs = torch.arange(w, dtype=logits.dtype, device=logits.device) * stride + (stride - 1) / 2
    ys = torch.arange(h, dtype=logits.dtype, device=logits.device) * stride + (stride - 1) / 2
    x = (probabilities.sum(2) * xs).sum(-1)
    y = (probabilities.sum(3) * ys).sum(-1)
    return torch.stack([x, y], dim=-1)


class ExportWrapper(nn.Module):
    """The four ONNX outputs of :class:`KeypointNet` (the heatmaps stay inside)."""

    def __init__(self, net: KeypointNet):
        super().__init__()
        self.net = net

    def forward(self, x):
        keypoints, log_scale, visible, quality, _ = self.net(x)
        return keypoints, log_scale, visible, quality
