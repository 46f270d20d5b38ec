"""BallNet: a small fully-convolutional single-shot ball detector (CenterNet-style) and its ONNX export.

Input (N, 1, H, W) float32 grey in [0, 1], H and W multiples of 16. Output (N, 4, H/4, W/4):
channel 0 the ball-centre heatmap logit, 1-2 the sub-cell centre offset (x, y) in cells, 3 the log of
the radius in px. Stride 4 with a full-resolution stem keeps 1.5 px radius balls; the stride-8 and
stride-16 branches (upsampled and added) give the context that tells a ball from a lamp or a strip.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F  # noqa: N812


def _cbr(cin: int, cout: int, k: int = 3, s: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, k, s, k // 2, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class _DwSep(nn.Module):
    """Depthwise 3x3 + pointwise 1x1 (with a residual when shapes allow): cheap spatial context."""

    def __init__(self, cin: int, cout: int, s: int = 1, dilation: int = 1) -> None:
        super().__init__()
        self.dw = nn.Conv2d(cin, cin, 3, s, dilation, dilation=dilation, groups=cin, bias=False)
        self.bn1 = nn.BatchNorm2d(cin)
        self.pw = nn.Conv2d(cin, cout, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.res = s == 1 and cin == cout

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.bn1(self.dw(x)))
        y = self.bn2(self.pw(y))
        return F.relu(y + x) if self.res else F.relu(y)


class BallNet(nn.Module):
    """Stem at full resolution, trunk at stride 4, context at strides 8 and 16, one stride-4 head."""

    def __init__(self, width: int = 16) -> None:
        super().__init__()
        w = width
        self.stem = nn.Sequential(_cbr(1, 8, 3, 2), _cbr(8, w, 3, 2))  # stride 4
        self.s4 = _DwSep(w, w)
        self.down8 = nn.Sequential(_DwSep(w, 2 * w, s=2), _DwSep(2 * w, 2 * w))
        self.down16 = nn.Sequential(_DwSep(2 * w, 2 * w, s=2), _DwSep(2 * w, 2 * w, dilation=2))
        self.lat8 = nn.Conv2d(2 * w, 2 * w, 1)
        self.lat4 = nn.Conv2d(2 * w, w, 1)
        self.fuse8 = _DwSep(2 * w, 2 * w)
        self.fuse4 = _DwSep(w, w)
        self.head = nn.Conv2d(w, 4, 1)
        nn.init.constant_(self.head.bias, 0.0)
        with torch.no_grad():
            self.head.bias[0] = -4.6  # prior: about 1 % of the cells hold a ball centre

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        f4 = self.s4(self.stem(x))
        f8 = self.down8(f4)
        f16 = self.down16(f8)
        f8 = self.fuse8(f8 + self.lat8(F.interpolate(f16, scale_factor=2.0, mode="nearest")))
        f4 = self.fuse4(f4 + self.lat4(F.interpolate(f8, scale_factor=2.0, mode="nearest")))
        return self.head(f4)


def export_onnx(model: BallNet, path: str, height: int = 480, width: int = 848) -> None:
    """Write the model as ONNX (opset 17, dynamic N/H/W) for onnxruntime; BatchNorm is folded by ORT."""
    model = model.eval()
    dummy = torch.zeros(1, 1, height, width)
    torch.onnx.export(
        model,
        (dummy,),
        path,
        input_names=["image"],
        output_names=["maps"],
        dynamic_axes={"image": {0: "n", 2: "h", 3: "w"}, "maps": {0: "n", 2: "h4", 3: "w4"}},
        opset_version=17,
        dynamo=False,
    )
