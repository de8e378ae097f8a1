"""A reference NoMaD in the released code's module layout, written for the tests: NoMaD_ViNT over
``efficientnet_pytorch`` encoders with BatchNorm swapped for GroupNorm, diffusion_policy's
ConditionalUnet1D (``blocks``, ``Downsample1d.conv``, ``Upsample1d.conv``) and NoMaD's DenseNetwork.
Its ``state_dict()`` has the names of the released ``nomad.pth``; its forward follows NoMaD's
(channel-stacked context, goal masks as padding keys, the rescaled mean pool)."""

from __future__ import annotations

import math

import torch
from efficientnet_pytorch import EfficientNet
from torch import nn


def group_norm_everywhere(module: nn.Module, features_per_group: int = 16) -> nn.Module:
    for parent in list(module.modules()):
        for name, child in list(parent.named_children()):
            if isinstance(child, nn.BatchNorm2d):
                setattr(
                    parent, name, nn.GroupNorm(child.num_features // features_per_group, child.num_features)
                )
    return module


class PositionalEncoding(nn.Module):
    def __init__(self, d_model: int, max_seq_len: int):
        super().__init__()
        pos = torch.arange(max_seq_len, dtype=torch.float).unsqueeze(1)
        div = torch.exp(torch.arange(0, d_model, 2).float() * (-math.log(10000.0) / d_model))
        enc = torch.zeros(max_seq_len, d_model)
        enc[:, 0::2], enc[:, 1::2] = torch.sin(pos * div), torch.cos(pos * div)
        self.register_buffer("pos_enc", enc.unsqueeze(0))

    def forward(self, x):
        return x + self.pos_enc[:, : x.size(1)]


class ReferenceVisionEncoder(nn.Module):
    def __init__(self, context_size=3, dim=256, heads=4, layers=4, ff=4):
        super().__init__()
        self.context_size, self.dim = context_size, dim
        self.obs_encoder = group_norm_everywhere(EfficientNet.from_name("efficientnet-b0", in_channels=3))
        self.goal_encoder = group_norm_everywhere(EfficientNet.from_name("efficientnet-b0", in_channels=6))
        self.compress_obs_enc = nn.Linear(1280, dim)
        self.compress_goal_enc = nn.Linear(1280, dim)
        self.positional_encoding = PositionalEncoding(dim, context_size + 2)
        self.sa_layer = nn.TransformerEncoderLayer(
            d_model=dim,
            nhead=heads,
            dim_feedforward=ff * dim,
            activation="gelu",
            batch_first=True,
            norm_first=True,
        )
        self.sa_encoder = nn.TransformerEncoder(self.sa_layer, num_layers=layers)
        goal_mask = torch.zeros((1, context_size + 2), dtype=torch.bool)
        goal_mask[:, -1] = True
        no_mask = torch.zeros((1, context_size + 2), dtype=torch.bool)
        self.all_masks = torch.cat([no_mask, goal_mask], dim=0)
        self.avg_pool_mask = torch.cat(
            [1 - no_mask.float(), (1 - goal_mask.float()) * ((context_size + 2) / (context_size + 1))], dim=0
        )

    def _pooled(self, encoder, images):
        features = encoder._avg_pooling(encoder.extract_features(images)).flatten(start_dim=1)
        return encoder._dropout(features)

    def forward(self, obs_img, goal_img, input_goal_mask):
        obsgoal = torch.cat([obs_img[:, 3 * self.context_size :], goal_img], dim=1)
        goal_encoding = self.compress_goal_enc(self._pooled(self.goal_encoder, obsgoal)).unsqueeze(1)
        frames = torch.cat(torch.split(obs_img, 3, dim=1), dim=0)
        obs_encoding = self.compress_obs_enc(self._pooled(self.obs_encoder, frames))
        obs_encoding = obs_encoding.reshape(self.context_size + 1, -1, self.dim).transpose(0, 1)
        tokens = torch.cat([obs_encoding, goal_encoding], dim=1)
        masks = input_goal_mask.long()
        padding = torch.index_select(self.all_masks, 0, masks)
        encoded = self.sa_encoder(self.positional_encoding(tokens), src_key_padding_mask=padding)
        encoded = encoded * torch.index_select(self.avg_pool_mask, 0, masks).unsqueeze(-1)
        return encoded.mean(dim=1)


class SinusoidalPosEmb(nn.Module):
    def __init__(self, dim):
        super().__init__()
        self.dim = dim

    def forward(self, x):
        half = self.dim // 2
        freq = torch.exp(torch.arange(half, device=x.device) * -(math.log(10000) / (half - 1)))
        emb = x[:, None] * freq[None, :]
        return torch.cat((emb.sin(), emb.cos()), dim=-1)


class Conv1dBlock(nn.Module):
    def __init__(self, inp, out, kernel_size, n_groups=8):
        super().__init__()
        self.block = nn.Sequential(
            nn.Conv1d(inp, out, kernel_size, padding=kernel_size // 2), nn.GroupNorm(n_groups, out), nn.Mish()
        )

    def forward(self, x):
        return self.block(x)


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


class AddHorizonAxis(nn.Module):  # einops Rearrange('batch t -> batch t 1')
    def forward(self, x):
        return x.unsqueeze(-1)


class ConditionalResidualBlock1D(nn.Module):
    def __init__(self, inp, out, cond_dim, kernel_size=3, n_groups=8):
        super().__init__()
        self.blocks = nn.ModuleList(
            [Conv1dBlock(inp, out, kernel_size, n_groups), Conv1dBlock(out, out, kernel_size, n_groups)]
        )
        self.cond_encoder = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, out), AddHorizonAxis())
        self.residual_conv = nn.Conv1d(inp, out, 1) if inp != out else nn.Identity()

    def forward(self, x, cond):
        out = self.blocks[0](x) + self.cond_encoder(cond)
        return self.blocks[1](out) + self.residual_conv(x)


class ConditionalUnet1D(nn.Module):
    def __init__(
        self, input_dim=2, global_cond_dim=256, step_dim=256, down_dims=(64, 128, 256), kernel_size=3
    ):
        super().__init__()
        dims = [input_dim, *down_dims]
        in_out = list(zip(dims[:-1], dims[1:]))
        cond_dim = step_dim + global_cond_dim
        self.diffusion_step_encoder = nn.Sequential(
            SinusoidalPosEmb(step_dim),
            nn.Linear(step_dim, step_dim * 4),
            nn.Mish(),
            nn.Linear(step_dim * 4, step_dim),
        )
        self.down_modules = nn.ModuleList(
            nn.ModuleList(
                [
                    ConditionalResidualBlock1D(a, b, cond_dim, kernel_size),
                    ConditionalResidualBlock1D(b, b, cond_dim, kernel_size),
                    Downsample1d(b) if i < len(in_out) - 1 else nn.Identity(),
                ]
            )
            for i, (a, b) in enumerate(in_out)
        )
        mid = dims[-1]
        self.mid_modules = nn.ModuleList(
            [ConditionalResidualBlock1D(mid, mid, cond_dim, kernel_size) for _ in range(2)]
        )
        self.up_modules = nn.ModuleList(
            nn.ModuleList(
                [
                    ConditionalResidualBlock1D(b * 2, a, cond_dim, kernel_size),
                    ConditionalResidualBlock1D(a, a, cond_dim, kernel_size),
                    Upsample1d(a),
                ]
            )
            for a, b in reversed(in_out[1:])
        )
        self.final_conv = nn.Sequential(
            Conv1dBlock(down_dims[0], down_dims[0], kernel_size), nn.Conv1d(down_dims[0], input_dim, 1)
        )

    def forward(self, sample, timestep, global_cond):
        x = sample.transpose(1, 2)
        timesteps = torch.as_tensor(timestep).reshape(-1).expand(sample.shape[0])
        cond = torch.cat([self.diffusion_step_encoder(timesteps), global_cond], dim=-1)
        skips = []
        for res1, res2, down in self.down_modules:
            x = res2(res1(x, cond), cond)
            skips.append(x)
            x = down(x)
        for block in self.mid_modules:
            x = block(x, cond)
        for res1, res2, up in self.up_modules:
            x = up(res2(res1(torch.cat([x, skips.pop()], dim=1), cond), cond))
        return self.final_conv(x).transpose(1, 2)


class DenseNetwork(nn.Module):
    def __init__(self, dim=256):
        super().__init__()
        self.network = nn.Sequential(
            nn.Linear(dim, dim // 4),
            nn.ReLU(),
            nn.Linear(dim // 4, dim // 16),
            nn.ReLU(),
            nn.Linear(dim // 16, 1),
        )

    def forward(self, x):
        return self.network(x.reshape(-1, self.network[0].in_features))


class ReferenceNoMaD(nn.Module):
    def __init__(self, context_size=3):
        super().__init__()
        self.vision_encoder = ReferenceVisionEncoder(context_size)
        self.noise_pred_net = ConditionalUnet1D()
        self.dist_pred_net = DenseNetwork()
