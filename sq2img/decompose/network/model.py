"""The SuperDec network: point-voxel encoder, transformer decoder over primitive queries, two heads.

Inputs are normalised point clouds (centred, inside the sphere of radius 0.5). The encoder is a
small PVCNN (Liu et al. 2019) in plain PyTorch: each block averages point features into a voxel
grid with ``index_add``, runs a 3D convolution there, reads the grid back at every point by
trilinear interpolation (``grid_sample``) and adds a per-point MLP branch. A transformer decoder
refines ``P`` queries (sinusoidal encodings plus a learned embedding) by self-attention and
cross-attention to the point features. The segmentation head gives the soft point-to-primitive
assignment (softmax over primitives); the primitive head gives scale, exponents in
``[0.1, 1.9]``, rotation (6D), translation and existence.

One deliberate change from the paper: the translation is the assignment-weighted centroid of the
points plus a bounded learned offset, rather than regressed from the query alone. It ties each
primitive to the points it claims, which lets a network trained for under an hour on two CPU
cores place primitives well.
"""

import math
from collections.abc import Mapping
from typing import Any

import torch
from torch import nn
from torch.nn import functional as F

from sq2img.decompose.fit import geometry

DEFAULT_CONFIG = {
    "primitives": 16,
    "hidden": 128,
    "layers": 3,
    "heads": 4,
    "voxel_channels": (32, 64, 128),
    "voxel_resolutions": (16, 12, 8),
    "extent": 0.6,
}


def _norm(channels):
    return nn.GroupNorm(min(8, channels), channels)


class PVConv(nn.Module):
    """One point-voxel convolution block: voxel branch (coarse context) + point branch (detail).

    Parameters
    ----------
    in_channels, out_channels : int
    resolution : int
        Voxels per side of the cube ``[-extent, extent]^3``.
    extent : float
        Half side of the voxelised cube, in normalised units.
    """

    def __init__(self, in_channels: int, out_channels: int, resolution: int, extent: float) -> None:
        super().__init__()
        self.resolution = resolution
        self.extent = extent
        self.voxel = nn.Sequential(
            nn.Conv3d(in_channels, out_channels, 3, padding=1),
            _norm(out_channels),
            nn.LeakyReLU(0.1),
        )
        self.point = nn.Sequential(nn.Linear(in_channels, out_channels), nn.LayerNorm(out_channels), nn.ReLU())

    def forward(self, features: torch.Tensor, coords: torch.Tensor) -> torch.Tensor:
        """Features (B, N, C_in) at coords (B, N, 3) -> (B, N, C_out)."""
        b, n, c = features.shape
        r = self.resolution
        unit = ((coords / self.extent).clamp(-1.0, 1.0) + 1.0) * 0.5  # [0, 1]
        cell = (unit * (r - 1)).round().long()
        # grid_sample reads the last coordinate as depth, so store z as the slowest index.
        flat = cell[..., 2] * r * r + cell[..., 1] * r + cell[..., 0]
        flat = flat + torch.arange(b, device=coords.device)[:, None] * r**3
        sums = features.new_zeros(b * r**3, c).index_add_(0, flat.reshape(-1), features.reshape(-1, c))
        counts = features.new_zeros(b * r**3).index_add_(0, flat.reshape(-1), features.new_ones(b * n))
        grid = (sums / counts.clamp_min(1.0)[:, None]).reshape(b, r, r, r, c).permute(0, 4, 1, 2, 3)
        grid = self.voxel(grid)
        sample_at = (unit * 2.0 - 1.0).reshape(b, 1, 1, n, 3)
        voxel_features = F.grid_sample(grid, sample_at, mode="bilinear", align_corners=True)
        voxel_features = voxel_features.reshape(b, -1, n).transpose(1, 2)
        return voxel_features + self.point(features)


def sinusoidal_encoding(count: int, dim: int) -> torch.Tensor:
    """Sinusoidal position encodings (count, dim) of the query indices (Vaswani et al.)."""
    position = torch.arange(count, dtype=torch.float32)[:, None]
    freq = torch.exp(torch.arange(0, dim, 2, dtype=torch.float32) * (-math.log(10000.0) / dim))
    enc = torch.zeros(count, dim)
    enc[:, 0::2] = torch.sin(position * freq)
    enc[:, 1::2] = torch.cos(position * freq)
    return enc


class SuperDec(nn.Module):
    """Feed-forward superquadric decomposer.

    Parameters
    ----------
    config : dict, optional
        Keys of :data:`DEFAULT_CONFIG`.
    """

    query_encoding: torch.Tensor  # a buffer: the queries' position encodings (P, H)

    def __init__(self, config: Mapping[str, Any] | None = None) -> None:
        super().__init__()
        self.config = {**DEFAULT_CONFIG, **(config or {})}
        cfg = self.config
        h, p = cfg["hidden"], cfg["primitives"]
        channels = [3, *cfg["voxel_channels"]]
        self.blocks = nn.ModuleList(
            PVConv(channels[k], channels[k + 1], cfg["voxel_resolutions"][k], cfg["extent"])
            for k in range(len(cfg["voxel_resolutions"]))
        )
        self.fuse = nn.Sequential(
            nn.Linear(sum(channels[1:]) + channels[-1], h), nn.LayerNorm(h), nn.ReLU(), nn.Linear(h, h)
        )
        self.register_buffer("query_encoding", sinusoidal_encoding(p, h), persistent=False)
        self.query_embedding = nn.Parameter(torch.zeros(p, h))
        layer = nn.TransformerDecoderLayer(h, cfg["heads"], 2 * h, dropout=0.0, batch_first=True, norm_first=True)
        self.decoder = nn.TransformerDecoder(layer, cfg["layers"])
        self.query_norm = nn.LayerNorm(h)
        self.point_projection = nn.Linear(h, h)
        hidden, last = nn.Linear(h, h), nn.Linear(h, 3 + 2 + 6 + 3 + 1)
        self.primitive_head = nn.Sequential(hidden, nn.ReLU(), last)
        with torch.no_grad():
            last.weight.mul_(0.1)
            last.bias.zero_()
            last.bias[0:3] = -1.5  # scale ~ 0.09 at start
            last.bias[5:11] = torch.tensor([1.0, 0.0, 0.0, 0.0, 1.0, 0.0])  # identity rotation
            last.bias[14] = 2.0  # start with every primitive present

    def encode(self, points: torch.Tensor) -> torch.Tensor:
        """Per-point features (B, N, H) of normalised points (B, N, 3)."""
        feats = points
        outputs = []
        for block in self.blocks:
            feats = block(feats, points)
            outputs.append(feats)
        pooled = feats.max(1, keepdim=True).values.expand(-1, points.shape[1], -1)
        return self.fuse(torch.cat([*outputs, pooled], -1))

    def forward(self, points: torch.Tensor) -> dict[str, torch.Tensor]:
        """Predict primitives and the point-to-primitive assignment.

        Parameters
        ----------
        points : (B, N, 3) torch.Tensor
            Normalised points.

        Returns
        -------
        dict of torch.Tensor
            ``scale`` (B, P, 3), ``exponents`` (B, P, 2) in [0.1, 1.9], ``rotation`` (B, P, 3, 3),
            ``translation`` (B, P, 3), ``exist`` (B, P) probabilities, ``exist_logit`` (B, P),
            ``assign`` (B, N, P) rows summing to 1; all in the normalised frame.
        """
        feats = self.encode(points)
        b = points.shape[0]
        queries = (self.query_encoding + self.query_embedding).expand(b, -1, -1)
        queries = self.query_norm(self.decoder(queries, feats))
        logits = torch.einsum("bnh,bph->bnp", self.point_projection(feats), queries) / math.sqrt(queries.shape[-1])
        assign = torch.softmax(logits, -1)
        raw = self.primitive_head(queries)
        mass = assign.sum(1)  # (B, P)
        centroid = torch.einsum("bnp,bnk->bpk", assign, points) / (mass[..., None] + 1e-6)
        return {
            "scale": 0.005 + 0.6 * torch.sigmoid(raw[..., 0:3]),
            "exponents": 0.1 + 1.8 * torch.sigmoid(raw[..., 3:5]),
            "rotation": geometry.rotation_6d_to_matrix(raw[..., 5:11]),
            "translation": centroid + 0.15 * torch.tanh(raw[..., 11:14]),
            "exist_logit": raw[..., 14],
            "exist": torch.sigmoid(raw[..., 14]),
            "assign": assign,
        }
