"""The hazard segmentation network: MobileNetV2 backbone + FPN-lite decoder (torch).

Input (N, 3, H, W) float32 RGB in [0, 1] (normalised inside the network); output
(N, C, H/2, W/2) class logits in hda.labels order. H and W must be multiples of 32.
"""

from hda.train import require_torch

torch = require_torch()
nn = torch.nn
F = torch.nn.functional

# (expansion t, channels c, repeats n, stride s) of MobileNetV2 (Sandler et al. 2018).
MNV2_SETTINGS = [
    (1, 16, 1, 1),
    (6, 24, 2, 2),
    (6, 32, 3, 2),
    (6, 64, 4, 2),
    (6, 96, 3, 1),
    (6, 160, 3, 2),
    (6, 320, 1, 1),
]
MEAN = (0.485, 0.456, 0.406)
STD = (0.229, 0.224, 0.225)


def make_divisible(v, divisor=8):
    """Round channels as torchvision's MobileNetV2 does."""
    new = max(divisor, int(v + divisor / 2) // divisor * divisor)
    if new < 0.9 * v:
        new += divisor
    return new


def conv_bn(cin, cout, k=3, s=1, groups=1, act=True):
    layers = [
        nn.Conv2d(cin, cout, k, s, (k - 1) // 2, groups=groups, bias=False),
        nn.BatchNorm2d(cout),
    ]
    if act:
        layers.append(nn.ReLU6(inplace=True))
    return nn.Sequential(*layers)


class InvertedResidual(nn.Module):
    def __init__(self, cin, cout, stride, t):
        super().__init__()
        hidden = int(round(cin * t))
        self.use_res = stride == 1 and cin == cout
        layers = []
        if t != 1:
            layers.append(conv_bn(cin, hidden, 1))
        layers += [
            conv_bn(hidden, hidden, 3, stride, groups=hidden),
            conv_bn(hidden, cout, 1, act=False),
        ]
        self.conv = nn.Sequential(*layers)

    def forward(self, x):
        return x + self.conv(x) if self.use_res else self.conv(x)


class MobileNetV2(nn.Module):
    """MobileNetV2 features; `forward` returns the maps at strides 2, 4, 8, 16, 32."""

    def __init__(self, width=1.0):
        super().__init__()
        c_in = make_divisible(32 * width)
        self.stem = conv_bn(3, c_in, 3, 2)
        blocks, self.taps, ch = [], [], []
        for t, c, n, s in MNV2_SETTINGS:
            c_out = make_divisible(c * width)
            for i in range(n):
                blocks.append(InvertedResidual(c_in, c_out, s if i == 0 else 1, t))
                c_in = c_out
            ch.append(c_out)
        self.blocks = nn.ModuleList(blocks)
        # Last block of each stride: 16 (s2), 24 (s4), 32 (s8), 96 (s16), 320 (s32).
        ends = []
        k = 0
        for _t, _c, n, _s in MNV2_SETTINGS:
            k += n
            ends.append(k - 1)
        self.tap_idx = [ends[0], ends[1], ends[2], ends[4], ends[6]]
        self.channels = [ch[0], ch[1], ch[2], ch[4], ch[6]]

    def forward(self, x):
        x = self.stem(x)
        out = []
        for i, b in enumerate(self.blocks):
            x = b(x)
            if i in self.tap_idx:
                out.append(x)
        return out


def sep_conv(c, cout=None):
    cout = cout or c
    return nn.Sequential(conv_bn(c, c, 3, groups=c), conv_bn(c, cout, 1))


class HazardNet(nn.Module):
    """MobileNetV2 (width multiplier) + FPN-lite top-down decoder, logits at stride 2.

    Args:
        n_classes: output classes (hda.labels order).
        width: MobileNetV2 width multiplier.
        fpn_ch: decoder channels.
    """

    def __init__(self, n_classes=5, width=0.5, fpn_ch=64):
        super().__init__()
        self.backbone = MobileNetV2(width)
        c2, c4, c8, c16, c32 = self.backbone.channels
        self.lat = nn.ModuleList([conv_bn(c, fpn_ch, 1) for c in (c4, c8, c16, c32)])
        self.smooth = nn.ModuleList([sep_conv(fpn_ch) for _ in range(3)])
        fine = fpn_ch // 2
        self.lat2 = conv_bn(c2, fine, 1)
        self.reduce = conv_bn(fpn_ch, fine, 1)
        self.head = nn.Sequential(sep_conv(fine), nn.Conv2d(fine, n_classes, 1))
        self.register_buffer("mean", torch.tensor(MEAN).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor(STD).view(1, 3, 1, 1))

    def forward(self, x):
        x = (x - self.mean) / self.std
        f2, f4, f8, f16, f32 = self.backbone(x)
        p = self.lat[3](f32)
        for lat, sm, f in zip(self.lat[2::-1], self.smooth[::-1], (f16, f8, f4), strict=False):
            p = sm(lat(f) + F.interpolate(p, size=f.shape[-2:], mode="nearest"))
        q = self.lat2(f2) + F.interpolate(self.reduce(p), size=f2.shape[-2:], mode="nearest")
        return self.head(q)
