"""A torch reference of DiPPeR's network and sampler: what the converter is tested against and
the inference benchmark's torch baseline. Needs torch (``pip install -e ".[test]"``).

Module names follow torchvision's ResNet-18 (after Diffusion Policy's ``replace_bn_with_gn``,
which keeps the ``bn*`` names) and Diffusion Policy's ``ConditionalUnet1D``, so a state_dict of
``nn.ModuleDict({"vision_encoder": ..., "noise_pred_net": ...})`` has the original key layout.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn


class BasicBlock(nn.Module):
    def __init__(self, cin, cout, stride, group_size=16):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = nn.GroupNorm(cout // group_size, cout)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = nn.GroupNorm(cout // group_size, cout)
        self.downsample = None
        if stride != 1 or cin != cout:
            self.downsample = nn.Sequential(
                nn.Conv2d(cin, cout, 1, stride, bias=False), nn.GroupNorm(cout // group_size, cout)
            )

    def forward(self, x):
        y = self.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        if self.downsample is not None:
            x = self.downsample(x)
        return self.relu(x + y)


class ResNetGN(nn.Module):
    """torchvision ResNet-18 topology, fc = Identity, BatchNorm -> GroupNorm(C // 16)."""

    def __init__(self, width=64, blocks=(2, 2, 2, 2), group_size=16):
        super().__init__()
        self.conv1 = nn.Conv2d(3, width, 7, 2, 3, bias=False)
        self.bn1 = nn.GroupNorm(width // group_size, width)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        cin = width
        for i, n in enumerate(blocks):
            cout = width * 2**i
            layer = []
            for j in range(n):
                layer.append(BasicBlock(cin, cout, 2 if (i > 0 and j == 0) else 1, group_size))
                cin = cout
            setattr(self, f"layer{i + 1}", nn.Sequential(*layer))
        self.n_layers = len(blocks)
        self.avgpool = nn.AdaptiveAvgPool2d(1)
        self.fc = nn.Identity()

    def forward(self, x):  # NCHW
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        for i in range(self.n_layers):
            x = getattr(self, f"layer{i + 1}")(x)
        return self.fc(torch.flatten(self.avgpool(x), 1))


class SinusoidalPosEmb(nn.Module):
    def __init__(self, dim):
        super().__init__()
        self.dim = dim

    def forward(self, x):
        half = self.dim // 2
        f = torch.exp(torch.arange(half, device=x.device) * -(math.log(10000) / (half - 1)))
        e = x[:, None].float() * f[None, :]
        return torch.cat((e.sin(), e.cos()), dim=-1)


class Conv1dBlock(nn.Module):
    def __init__(self, cin, cout, k, n_groups=8):
        super().__init__()
        self.block = nn.Sequential(
            nn.Conv1d(cin, cout, k, padding=k // 2), nn.GroupNorm(n_groups, cout), nn.Mish()
        )

    def forward(self, x):
        return self.block(x)


class ConditionalResidualBlock1D(nn.Module):
    def __init__(self, cin, cout, cond_dim, k=3, n_groups=8, cond_predict_scale=False):
        super().__init__()
        self.blocks = nn.ModuleList(
            [Conv1dBlock(cin, cout, k, n_groups), Conv1dBlock(cout, cout, k, n_groups)]
        )
        self.out_channels = cout
        self.cond_predict_scale = cond_predict_scale
        n = cout * 2 if cond_predict_scale else cout
        self.cond_encoder = nn.Sequential(
            nn.Mish(), nn.Linear(cond_dim, n), nn.Unflatten(-1, (-1, 1))
        )
        self.residual_conv = nn.Conv1d(cin, cout, 1) if cin != cout else nn.Identity()

    def forward(self, x, cond):
        out = self.blocks[0](x)
        emb = self.cond_encoder(cond)
        if self.cond_predict_scale:
            emb = emb.reshape(emb.shape[0], 2, self.out_channels, 1)
            out = emb[:, 0] * out + emb[:, 1]
        else:
            out = out + emb
        out = self.blocks[1](out)
        return out + self.residual_conv(x)


class Downsample1d(nn.Module):
    def __init__(self, dim):
        super().__init__()
        self.conv = nn.Conv1d(dim, dim, 3, 2, 1)

    def forward(self, x):
        return self.conv(x)


class Upsample1d(nn.Module):
    def __init__(self, dim):
        super().__init__()
        self.conv = nn.ConvTranspose1d(dim, dim, 4, 2, 1)

    def forward(self, x):
        return self.conv(x)


class ConditionalUnet1D(nn.Module):
    def __init__(
        self,
        input_dim,
        global_cond_dim,
        diffusion_step_embed_dim=256,
        down_dims=(256, 512, 1024),
        kernel_size=5,
        n_groups=8,
        cond_predict_scale=False,
    ):
        super().__init__()
        all_dims = [input_dim, *down_dims]
        d = diffusion_step_embed_dim
        self.diffusion_step_encoder = nn.Sequential(
            SinusoidalPosEmb(d), nn.Linear(d, d * 4), nn.Mish(), nn.Linear(d * 4, d)
        )
        cond_dim = d + global_cond_dim
        in_out = list(zip(all_dims[:-1], all_dims[1:], strict=True))
        blk = lambda a, b: ConditionalResidualBlock1D(
            a, b, cond_dim, kernel_size, n_groups, cond_predict_scale
        )
        mid = all_dims[-1]
        self.mid_modules = nn.ModuleList([blk(mid, mid), blk(mid, mid)])
        self.down_modules = nn.ModuleList()
        for i, (a, b) in enumerate(in_out):
            last = i >= len(in_out) - 1
            self.down_modules.append(
                nn.ModuleList([blk(a, b), blk(b, b), nn.Identity() if last else Downsample1d(b)])
            )
        self.up_modules = nn.ModuleList()
        for i, (a, b) in enumerate(reversed(in_out[1:])):
            last = i >= len(in_out) - 1
            self.up_modules.append(
                nn.ModuleList([blk(b * 2, a), blk(a, a), nn.Identity() if last else Upsample1d(a)])
            )
        self.final_conv = nn.Sequential(
            Conv1dBlock(down_dims[0], down_dims[0], kernel_size, n_groups),
            nn.Conv1d(down_dims[0], input_dim, 1),
        )

    def forward(self, sample, timestep, global_cond):  # sample [B, T, C]
        x = sample.moveaxis(-1, -2)
        g = torch.cat([self.diffusion_step_encoder(timestep), global_cond], dim=-1)
        h = []
        for res, res2, down in self.down_modules:
            x = res2(res(x, g), g)
            h.append(x)
            x = down(x)
        for m in self.mid_modules:
            x = m(x, g)
        for res, res2, up in self.up_modules:
            x = torch.cat((x, h.pop()), dim=1)
            x = up(res2(res(x, g), g))
        return self.final_conv(x).moveaxis(-1, -2)


def make_torch_model(cfg) -> nn.ModuleDict:
    """A ModuleDict with the same architecture as a :class:`dippest_jax.model.ModelConfig`."""
    parts = {}
    if cfg.encoder is not None:
        e = cfg.encoder
        parts["vision_encoder"] = ResNetGN(e.width, e.blocks, e.group_size)
    if cfg.unet is not None:
        u = cfg.unet
        parts["noise_pred_net"] = ConditionalUnet1D(
            u.input_dim,
            u.global_cond_dim,
            u.step_embed_dim,
            u.down_dims,
            u.kernel_size,
            u.n_groups,
            u.cond_predict_scale,
        )
    return nn.ModuleDict(parts)


def perturb_(model: nn.Module, seed: int = 0, scale: float = 0.3) -> nn.Module:
    """Randomise every parameter, norm affines away from 1 / 0, so no term is hidden."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in model.named_parameters():
            noise = torch.randn(p.shape, generator=g)
            if p.ndim == 1 and ("bn" in name or "block.1" in name or "downsample.1" in name):
                p.copy_((1.0 if name.endswith("weight") else 0.0) + scale * noise)
            else:
                p.add_(0.1 * scale * noise * (p.std() if p.numel() > 1 else 1.0))
    return model


def torch_global_cond(model: nn.ModuleDict, cfg, image_nhwc, start, goal):
    feat = model["vision_encoder"](image_nhwc.permute(0, 3, 1, 2))
    parts = {"image": feat, "start": start, "goal": goal}
    return torch.cat([parts[p] for p in cfg.layout.cond_order], dim=-1)


class TorchSampler:
    """Batched DDPM / DDIM(eta=0) sampling with a torch model, for the benchmark."""

    def __init__(self, model, cfg, sched, kind: str, horizon: int, device, unet_fn=None):
        self.model, self.cfg, self.kind, self.horizon = model, cfg, kind, horizon
        self.device = device
        self.ac = torch.tensor(np.asarray(sched.alphas_cumprod), device=device)
        self.ts = [int(t) for t in np.asarray(sched.timesteps)]
        self.ratio = sched.step_ratio
        self.final = torch.tensor(float(sched.final_alpha_cumprod), device=device)
        self.unet = model["noise_pred_net"] if unet_fn is None else unet_fn

    @torch.no_grad()
    def __call__(self, images_nhwc, starts, goals, generator=None):
        cond = torch_global_cond(self.model, self.cfg, images_nhwc, starts, goals)
        b = images_nhwc.shape[0]
        x = torch.randn((b, self.horizon, 2), device=self.device, generator=generator)
        for t in self.ts:
            k = torch.full((b,), t, device=self.device, dtype=torch.long)
            eps = self.unet(x, k, cond).float()
            a_t = self.ac[t]
            prev = t - self.ratio
            a_prev = self.ac[prev] if prev >= 0 else self.final
            x0 = ((x - (1 - a_t).sqrt() * eps) / a_t.sqrt()).clamp(-1, 1)
            if self.kind == "ddim":
                x = a_prev.sqrt() * x0 + (1 - a_prev).sqrt() * eps
            else:
                cur_a = a_t / a_prev
                b_t, b_prev = 1 - a_t, 1 - a_prev
                x = (a_prev.sqrt() * (1 - cur_a) / b_t) * x0 + (cur_a.sqrt() * b_prev / b_t) * x
                if t > 0:
                    var = (b_prev / b_t * (1 - cur_a)).clamp(min=1e-20)
                    x = x + var.sqrt() * torch.randn(
                        x.shape, device=self.device, generator=generator
                    )
        return x
