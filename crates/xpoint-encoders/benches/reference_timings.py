"""PyTorch timings that the encoder and model benchmarks are compared against, on the same
machine and in the same sitting: timm's SwinV2-T (window 8) and Swin-T, and the reference's
SuperPoint-size CNN (VGG encoder, interest-point and descriptor heads, batch norm after each
ReLU). Random weights; CPU, 2 threads, fp32. Needs `pip install torch timm`.

    python xpoint-encoders/benches/reference_timings.py [runs]

Prints the median (and min, max) of `runs` timed calls after one warm-up call per case, for
the same shapes as `cargo bench -p xpoint-encoders --bench swin` and
`cargo bench -p xpoint-heads --bench cnn_model -- forward`.
"""
import sys

import timm
import torch
from torch import nn

from timing import median_time

torch.set_num_threads(2)
torch.manual_seed(0)


def conv_unit(cin, cout, k=3):
    return [nn.Conv2d(cin, cout, k, padding=k // 2), nn.ReLU(), nn.BatchNorm2d(cout)]


class SuperPointSize(nn.Module):
    """The reference CNN's layout: 1→64→64, pool, 64→64→64, pool, 64→128→128, pool,
    128→128→128; heads 128→256→65 and 128→256→256."""

    def __init__(self):
        super().__init__()
        widths = [(1, 64), (64, 64), None, (64, 64), (64, 64), None,
                  (64, 128), (128, 128), None, (128, 128), (128, 128)]
        layers = []
        for w in widths:
            layers += [nn.MaxPool2d(2)] if w is None else conv_unit(*w)
        self.encoder = nn.Sequential(*layers)
        self.det = nn.Sequential(*conv_unit(128, 256), *conv_unit(256, 65, 1))
        self.desc = nn.Sequential(*conv_unit(128, 256), *conv_unit(256, 256, 1))

    def forward(self, x):
        f = self.encoder(x)
        return self.det(f), self.desc(f)


def forward_case(model, x):
    model.eval()

    def step():
        with torch.no_grad():
            model(x)
    return step


def backward_case(model, x):
    model.train()

    def step():
        model.zero_grad(set_to_none=True)
        model(x).pow(2).mean().backward()
    return step


class Features(nn.Module):
    def __init__(self, m):
        super().__init__()
        self.m = m

    def forward(self, x):
        return self.m.forward_features(x)


def main():
    runs = int(sys.argv[1]) if len(sys.argv) > 1 else 10
    def swin(name, h, w, drop_path=0.0):
        return Features(timm.create_model(name, pretrained=False, img_size=(h, w), num_classes=0,
                                          drop_path_rate=drop_path))
    cases = [
        ("swinv2_tiny_window8_256 forward 1x3x256x256",
         lambda: forward_case(swin("swinv2_tiny_window8_256", 256, 256), torch.rand(1, 3, 256, 256))),
        ("swinv2_tiny_window8_256 forward 1x3x512x640",
         lambda: forward_case(swin("swinv2_tiny_window8_256", 512, 640), torch.rand(1, 3, 512, 640))),
        # Stochastic depth 0.2 as the reference trains (spec §4.3) and as our default config;
        # timm's default is 0, which the second case keeps for a like-for-like check.
        ("swinv2_tiny_window8_256 forward+backward 4x3x256x256 (drop path 0.2)",
         lambda: backward_case(swin("swinv2_tiny_window8_256", 256, 256, 0.2),
                               torch.rand(4, 3, 256, 256))),
        ("swinv2_tiny_window8_256 forward+backward 4x3x256x256 (drop path 0)",
         lambda: backward_case(swin("swinv2_tiny_window8_256", 256, 256), torch.rand(4, 3, 256, 256))),
        ("swin_tiny_patch4_window7_224 forward 1x3x224x224",
         lambda: forward_case(swin("swin_tiny_patch4_window7_224", 224, 224), torch.rand(1, 3, 224, 224))),
        ("SuperPoint-size CNN forward 1x1x512x640",
         lambda: forward_case(SuperPointSize(), torch.rand(1, 1, 512, 640))),
    ]
    for label, make in cases:
        step = make()
        n = max(3, runs // 3) if "backward" in label else runs
        med, lo, hi = median_time(step, n)
        print(f"{label}: median {med * 1000:.1f} ms (min {lo * 1000:.1f}, max {hi * 1000:.1f})",
              flush=True)


if __name__ == "__main__":
    main()
