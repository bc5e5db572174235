"""The reference's VMamba encoder on the CPU, in plain PyTorch, as the speed baseline of
`cargo bench -p xpoint-encoders --bench vmamba` (spec §4.4: forward type `v05_noz`, d_state 1,
ssm ratio 1, patch embed v2, downsample v3, depths 2-2-2-2, DCR depth-to-space of block 4).

The reference's selective scan has no CPU kernel: off the GPU it runs its plain-torch scan, a
Python loop over the sequence that carries the state `h` of every (batch, direction, channel)
from one token to the next. This file does the same, so its timings are those of the
reference's pure-PyTorch path. Needs `pip install torch safetensors`.

    python xpoint-encoders/benches/reference_vmamba.py check FIXTURE_DIR
    python xpoint-encoders/benches/reference_vmamba.py time [runs]
    python xpoint-encoders/benches/reference_vmamba.py step forward_backward [runs]

`check` loads `../shared/fixtures/encoders/vmamba_xpoint_small` (the XPoint repository's own
encoder at EMBED_DIM 16) and prints the largest difference of every stage activation and of the
output, so that the timed model is known to be the reference's. `time` prints the median (min,
max) of the three benchmark cases with random weights; `step` times one case alone.
"""
import math
import sys

import torch
import torch.nn.functional as F
from torch import nn

from timing import median_time

torch.set_num_threads(2)
torch.manual_seed(0)


class ChannelLastNorm(nn.LayerNorm):
    """LayerNorm over the channels of a B×C×H×W tensor, through channel-last."""

    def forward(self, x):
        return super().forward(x.permute(0, 2, 3, 1)).permute(0, 3, 1, 2)


class ToChannelLast(nn.Module):
    def forward(self, x):
        return x.permute(0, 2, 3, 1)


class ToChannelFirst(nn.Module):
    def forward(self, x):
        return x.permute(0, 3, 1, 2)


def patch_embed_v2(cin, dim):
    # Indices 0, 2, 5, 7 hold the weights, as in the reference's state dict.
    return nn.Sequential(
        nn.Conv2d(cin, dim // 2, 3, 2, 1), ToChannelLast(), nn.LayerNorm(dim // 2),
        ToChannelFirst(), nn.GELU(), nn.Conv2d(dim // 2, dim, 3, 2, 1), ToChannelLast(),
        nn.LayerNorm(dim))


def downsample_v3(dim):
    return nn.Sequential(ToChannelFirst(), nn.Conv2d(dim, 2 * dim, 3, 2, 1), ToChannelLast(),
                         nn.LayerNorm(2 * dim))


def selective_scan(u, delta, a, b, c, d, delta_bias):
    """u, delta: B×KD×L; a: KD×N; b, c: B×K×N×L; d, delta_bias: KD → B×KD×L."""
    batch, k, n, length = b.shape
    kd = u.shape[1]
    delta = F.softplus(delta + delta_bias[None, :, None])
    b = b.unsqueeze(2).expand(batch, k, kd // k, n, length).reshape(batch, kd, n, length)
    c = c.unsqueeze(2).expand(batch, k, kd // k, n, length).reshape(batch, kd, n, length)
    decay = torch.exp(delta.unsqueeze(-1) * a[:, None])           # B×KD×L×N
    drive = (delta * u).unsqueeze(-1) * b.transpose(2, 3)   # B×KD×L×N
    h = u.new_zeros(batch, kd, n)
    ys = []
    for t in range(length):
        h = decay[:, :, t] * h + drive[:, :, t]
        ys.append((h * c[:, :, :, t]).sum(-1))
    return torch.stack(ys, dim=2) + u * d[None, :, None]


class SS2D(nn.Module):
    def __init__(self, dim, d_state=1, k=4):
        super().__init__()
        rank = math.ceil(dim / 16)
        self.rank, self.d_state, self.k = rank, d_state, k
        self.in_proj = nn.Linear(dim, dim, bias=False)
        self.conv2d = nn.Conv2d(dim, dim, 3, padding=1, groups=dim, bias=False)
        self.x_proj_weight = nn.Parameter(
            torch.empty(k, rank + 2 * d_state, dim).uniform_(-dim ** -0.5, dim ** -0.5))
        self.dt_projs_weight = nn.Parameter(
            torch.empty(k, dim, rank).uniform_(-rank ** -0.5, rank ** -0.5))
        dt = torch.exp(torch.rand(k, dim) * (math.log(0.1) - math.log(1e-3)) + math.log(1e-3))
        dt = dt.clamp(min=1e-4)
        self.dt_projs_bias = nn.Parameter(dt + torch.log(-torch.expm1(-dt)))
        self.A_logs = nn.Parameter(
            torch.log(torch.arange(1, d_state + 1, dtype=torch.float32)).repeat(k * dim, 1))
        self.Ds = nn.Parameter(torch.ones(k * dim))
        self.out_norm = nn.LayerNorm(dim)
        self.out_proj = nn.Linear(dim, dim, bias=False)

    def forward(self, x):                                   # B×H×W×C
        u = F.silu(self.conv2d(self.in_proj(x).permute(0, 3, 1, 2)))
        batch, dim, h, w = u.shape
        length, k, n, r = h * w, self.k, self.d_state, self.rank
        rows, cols = u.flatten(2), u.transpose(2, 3).flatten(2)
        xs = torch.stack([rows, cols, rows.flip(-1), cols.flip(-1)], dim=1)    # B×K×D×L
        proj = F.conv1d(xs.reshape(batch, k * dim, length),
                        self.x_proj_weight.reshape(-1, dim, 1), groups=k)
        proj = proj.view(batch, k, r + 2 * n, length)
        dts, bs, cs = torch.split(proj, [r, n, n], dim=2)
        dts = F.conv1d(dts.reshape(batch, k * r, length),
                       self.dt_projs_weight.reshape(k * dim, r, 1), groups=k)
        ys = selective_scan(xs.reshape(batch, k * dim, length), dts,
                            -torch.exp(self.A_logs), bs, cs, self.Ds,
                            self.dt_projs_bias.reshape(-1)).view(batch, k, dim, length)
        ys = ys[:, 0:2] + ys[:, 2:4].flip(-1)
        y = ys[:, 0] + ys[:, 1].view(batch, dim, w, h).transpose(2, 3).flatten(2)
        y = self.out_norm(y.view(batch, dim, h, w).permute(0, 2, 3, 1))
        return self.out_proj(y)


def drop_path(x, p, training):
    if p == 0.0 or not training:
        return x
    keep = torch.rand(x.shape[0], 1, 1, 1) >= p
    return x * keep / (1.0 - p)


class VSSBlock(nn.Module):
    def __init__(self, dim, drop_path_rate):
        super().__init__()
        self.drop = drop_path_rate
        self.norm = nn.LayerNorm(dim)
        self.op = SS2D(dim)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = nn.Module()
        self.mlp.fc1 = nn.Linear(dim, 4 * dim)
        self.mlp.fc2 = nn.Linear(4 * dim, dim)

    def forward(self, x):
        x = x + drop_path(self.op(self.norm(x)), self.drop, self.training)
        mlp = self.mlp.fc2(F.gelu(self.mlp.fc1(self.norm2(x))))
        return x + drop_path(mlp, self.drop, self.training)


class VSSM(nn.Module):
    def __init__(self, dim=96, depths=(2, 2, 2, 2), drop_path_rate=0.2):
        super().__init__()
        self.patch_embed = patch_embed_v2(3, dim)
        rates = torch.linspace(0, drop_path_rate, sum(depths)).tolist()
        self.layers = nn.ModuleList()
        for i, depth in enumerate(depths):
            stage = nn.Module()
            stage.blocks = nn.Sequential(*[VSSBlock(dim, rates.pop(0)) for _ in range(depth)])
            stage.downsample = downsample_v3(dim) if i + 1 < len(depths) else nn.Identity()
            self.layers.append(stage)
            dim = dim * 2 if i + 1 < len(depths) else dim
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.trunc_normal_(m.weight, std=0.02)
                if m.bias is not None:
                    nn.init.zeros_(m.bias)

    def forward(self, x, acts=None):
        x = self.patch_embed(x)                              # B×H/4×W/4×C
        if acts is not None:
            acts["act.patch_embed"] = x
        for i, stage in enumerate(self.layers):
            x = stage.downsample(stage.blocks(x))
            if acts is not None:
                acts[f"act.layers.{i}"] = x
        x = x.permute(0, 3, 1, 2)                            # B×C×h×w
        batch, c, h, w = x.shape
        # DCR depth-to-space: channel (i·4 + j)·C/16 + c goes to row 4h + i, column 4w + j.
        x = x.view(batch, 4, 4, c // 16, h, w).permute(0, 3, 4, 1, 5, 2)
        return x.reshape(batch, c // 16, 4 * h, 4 * w)


def check(folder):
    from safetensors.torch import load_file
    import json
    meta = json.load(open(f"{folder}/meta.json"))
    model = VSSM(meta["dims"], meta["depths"]).eval()
    missing, unused = model.load_state_dict(load_file(f"{folder}/weights.safetensors"), strict=False)
    if missing or unused:
        sys.exit(f"keys do not match: missing {missing}, unused {unused}")
    io = load_file(f"{folder}/io.safetensors")
    acts = {}
    with torch.no_grad():
        out = model(io["input"], acts)
    worst = 0.0
    for name, got in [*acts.items(), ("output", out)]:
        diff = (got - io[name]).abs().max().item()
        scale = io[name].abs().max().item()
        worst = max(worst, diff / max(scale, 1e-12))
        print(f"{name}: max |diff| {diff:.2e} (largest value {scale:.2e})")
    if worst > 1e-3:
        sys.exit(f"relative difference {worst:.2e} is above 1e-3")


def forward_case(h, w):
    model = VSSM().eval()
    x = torch.rand(1, 3, h, w)

    def step():
        with torch.no_grad():
            model(x)
    return step


def forward_backward_case():
    model = VSSM().train()
    x = torch.rand(4, 3, 256, 256)

    def step():
        model.zero_grad(set_to_none=True)
        model(x).pow(2).mean().backward()
    return step


CASES = {
    "forward_256x256": lambda: forward_case(256, 256),
    "forward_512x640": lambda: forward_case(512, 640),
    "forward_backward": forward_backward_case,
}


def timed(label, runs):
    med, lo, hi = median_time(CASES[label](), runs)
    print(f"VMamba-T {label}: median {med * 1000:.0f} ms (min {lo * 1000:.0f}, "
          f"max {hi * 1000:.0f})", flush=True)


def main():
    mode = sys.argv[1] if len(sys.argv) > 1 else "time"
    if mode == "check":
        check(sys.argv[2])
    elif mode == "step":
        timed(sys.argv[2], int(sys.argv[3]) if len(sys.argv) > 3 else 5)
    elif mode == "time":
        runs = int(sys.argv[2]) if len(sys.argv) > 2 else 5
        for label in CASES:
            timed(label, runs)
    else:
        sys.exit(f"unknown mode {mode!r}: expected check, time or step")


if __name__ == "__main__":
    main()
