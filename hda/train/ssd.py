"""The paper's detector architecture, for latency comparison only (untrained).

MobileNetV2 (width 1.0) + FPN-lite (P3-P7, depth 128, as the TF Object Detection API's
``ssd_mobilenet_v2_fpnlite``) + SSD heads (shared 4 x separable-conv box and class
towers, 6 anchors per location), box decoding in the graph; NMS on the CPU with OpenCV
(top 1000 per class, IoU 0.6, 100 kept), as a deployment would. Classes: rock, crater,
shadow (+ background). Timed against the shipped network by `hda.train.latency`.
"""

from __future__ import annotations

import cv2
import numpy as np

from hda.train import require_torch

torch = require_torch()
nn = torch.nn
F = torch.nn.functional

from hda.train.model import MEAN, STD, MobileNetV2, conv_bn  # noqa: E402

N_ANCHORS = 6
SCALES = (2.0**0, 2.0**0.5)
RATIOS = (1.0, 2.0, 0.5)


def _sep(c):
    return nn.Sequential(conv_bn(c, c, 3, groups=c), conv_bn(c, c, 1))


def make_anchors(width: int, height: int, strides=(8, 16, 32, 64, 128)) -> np.ndarray:
    """(A, 4) anchors (cx, cy, w, h) in pixels, level by level, row-major, 6 per cell."""
    out = []
    for s in strides:
        ny, nx = -(-height // s), -(-width // s)
        cy, cx = np.meshgrid((np.arange(ny) + 0.5) * s, (np.arange(nx) + 0.5) * s, indexing="ij")
        base = 4.0 * s
        wh = [(base * k * np.sqrt(r), base * k / np.sqrt(r)) for k in SCALES for r in RATIOS]
        cell = np.stack([cx.ravel(), cy.ravel()], 1)
        a = np.concatenate(
            [np.concatenate([cell, np.tile([[w, h]], (len(cell), 1))], 1)[:, None] for w, h in wh],
            1,
        )
        out.append(a.reshape(-1, 4))
    return np.concatenate(out).astype(np.float32)


class SsdFpnLite(nn.Module):
    """MobileNetV2 + FPN-lite + SSD heads; forward gives decoded boxes (x0, y0, w, h)
    in pixels and sigmoid class scores. Set ``anchors`` (`make_anchors`) before use."""

    def __init__(self, n_classes=3, depth=128, width=1.0):
        super().__init__()
        self.backbone = MobileNetV2(width)
        _, _, c8, c16, c32 = self.backbone.channels
        self.lat = nn.ModuleList([conv_bn(c, depth, 1) for c in (c8, c16, c32)])
        self.smooth = nn.ModuleList([_sep(depth) for _ in range(2)])
        self.down = nn.ModuleList(
            [
                nn.Sequential(conv_bn(depth, depth, 3, 2, groups=depth), conv_bn(depth, depth, 1))
                for _ in range(2)
            ]
        )
        self.box_tower = nn.Sequential(*[_sep(depth) for _ in range(4)])
        self.cls_tower = nn.Sequential(*[_sep(depth) for _ in range(4)])
        self.box_out = nn.Conv2d(depth, N_ANCHORS * 4, 3, padding=1)
        self.cls_out = nn.Conv2d(depth, N_ANCHORS * n_classes, 3, padding=1)
        self.n_classes = n_classes
        self.register_buffer("mean", torch.tensor(MEAN).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor(STD).view(1, 3, 1, 1))
        self.anchors = None

    def forward(self, x):
        x = (x - self.mean) / self.std
        _, _, f8, f16, f32 = self.backbone(x)
        p5 = self.lat[2](f32)
        p4 = self.smooth[1](
            self.lat[1](f16) + F.interpolate(p5, size=f16.shape[-2:], mode="nearest")
        )
        p3 = self.smooth[0](self.lat[0](f8) + F.interpolate(p4, size=f8.shape[-2:], mode="nearest"))
        p6 = self.down[0](p5)
        p7 = self.down[1](p6)
        boxes, scores = [], []
        for p in (p3, p4, p5, p6, p7):
            n = p.shape[0]
            b = self.box_out(self.box_tower(p)).permute(0, 2, 3, 1).reshape(n, -1, 4)
            c = self.cls_out(self.cls_tower(p)).permute(0, 2, 3, 1).reshape(n, -1, self.n_classes)
            boxes.append(b)
            scores.append(c)
        d = torch.cat(boxes, 1)
        s = torch.cat(scores, 1).sigmoid()
        a = self.anchors
        # SSD decoding (variances 10, 10, 5, 5) to (x0, y0, w, h) pixels.
        cxy = a[:, :2] + d[..., :2] / 10.0 * a[:, 2:]
        wh = a[:, 2:] * torch.exp(d[..., 2:] / 5.0)
        return torch.cat([cxy - wh / 2, wh], -1), s


def nms(boxes: np.ndarray, scores: np.ndarray, top_k=1000, iou=0.6, keep=100):
    """Per-class top-k then batched NMS (OpenCV); returns kept indices, classes, scores."""
    idx, cls, sc = [], [], []
    for c in range(scores.shape[1]):
        s = scores[:, c]
        k = min(top_k, len(s))
        sel = np.argpartition(-s, k - 1)[:k]
        idx.append(sel)
        cls.append(np.full(k, c))
        sc.append(s[sel])
    idx, cls, sc = np.concatenate(idx), np.concatenate(cls), np.concatenate(sc)
    kept = cv2.dnn.NMSBoxesBatched(
        boxes[idx].tolist(), sc.tolist(), cls.tolist(), 0.0, iou, top_k=keep
    )
    kept = np.asarray(kept, int).ravel()
    return idx[kept], cls[kept], sc[kept]


def export_ssd(path, width: int, height: int) -> None:
    """Export an untrained `SsdFpnLite` for a (1, 3, height, width) input to ONNX at path."""
    model = SsdFpnLite().eval()
    model.anchors = torch.from_numpy(make_anchors(width, height))
    x = torch.rand(1, 3, height, width)
    torch.onnx.export(
        model,
        (x,),
        str(path),
        input_names=["image"],
        output_names=["boxes", "scores"],
        opset_version=17,
        dynamo=False,
    )
