"""Feature encodings batched over persons: tri-planes and Fourier features, and batched MLPs.

A tri-plane stores three axis-aligned feature planes per person; a point's feature is the sum of
its bilinear samples on the xy, xz and yz planes. One ``grid_sample`` call serves every person
and plane. Measured on the project's 2-core CPU, a 3x16x128^2 tri-plane with a 2x64 decoder runs
~180x faster (forward + backward) than the paper's 8x256 MLP.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class TriPlane(nn.Module):
    """Per-person tri-plane features over the cube [-1, 1]^3."""

    def __init__(self, persons: int, channels: int, resolution: int, init_std: float = 1e-3) -> None:
        super().__init__()
        self.channels = channels
        self.planes = nn.Parameter(torch.randn(persons * 3, channels, resolution, resolution) * init_std)

    @property
    def out_dim(self) -> int:
        return self.channels

    def forward(self, x: Tensor) -> Tensor:
        """x [P, N, 3] in [-1, 1] -> features [P, N, C]."""
        P, N, _ = x.shape
        coords = torch.stack([x[..., [0, 1]], x[..., [0, 2]], x[..., [1, 2]]], dim=1)  # [P,3,N,2]
        grid = coords.reshape(P * 3, N, 1, 2)
        feat = F.grid_sample(self.planes, grid, mode="bilinear", padding_mode="border", align_corners=True)
        return feat.reshape(P, 3, self.channels, N).sum(1).transpose(1, 2)

    def tv_loss(self) -> Tensor:
        """Total variation of the planes, a smoothness prior for unobserved regions."""
        p = self.planes
        return (p[..., 1:, :] - p[..., :-1, :]).pow(2).mean() + (p[..., :, 1:] - p[..., :, :-1]).pow(2).mean()


class Fourier(nn.Module):
    """NeRF positional encoding: x, sin(2^k pi x), cos(2^k pi x) for k < frequencies."""

    def __init__(self, frequencies: int, in_dim: int = 3) -> None:
        super().__init__()
        self.register_buffer("scales", (2.0 ** torch.arange(frequencies)) * math.pi, persistent=False)
        self.out_dim = in_dim * (1 + 2 * frequencies)

    def forward(self, x: Tensor) -> Tensor:
        xs = x[..., None] * self.scales  # [..., D, K]
        enc = torch.cat([torch.sin(xs), torch.cos(xs)], dim=-1).flatten(-2)
        return torch.cat([x, enc], dim=-1)


class BatchedMLP(nn.Module):
    """An MLP with independent weights per person, applied with one bmm per layer.

    ``skip`` re-injects the input at that hidden layer (the paper's MLP skips at layer 4).
    ``compute_dtype`` (None: the parameters' dtype, float32) runs every layer but the last in
    that dtype, e.g. ``torch.bfloat16`` for tensor cores; the last layer, whose output is an
    SDF residual or a colour that small steps must move, stays in float32. Parameters and
    gradients stay float32 (the casts are differentiable), so no loss scaling is needed.
    """

    compute_dtype: torch.dtype | None = None

    def __init__(
        self,
        persons: int,
        in_dim: int,
        hidden: int,
        layers: int,
        out_dim: int,
        activation: str = "relu",
        skip: int | None = None,
        softplus_beta: float = 100.0,
    ) -> None:
        super().__init__()
        dims = [in_dim] + [hidden] * layers + [out_dim]
        self.skip = skip
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for i in range(len(dims) - 1):
            d_in = dims[i] + (in_dim if skip is not None and i == skip else 0)
            w = torch.empty(persons, d_in, dims[i + 1])
            for p in range(persons):
                nn.init.kaiming_uniform_(w[p].T, a=math.sqrt(5))
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(torch.zeros(persons, 1, dims[i + 1])))
        if activation == "softplus":
            self.act = lambda t: F.softplus(t, beta=softplus_beta)
        else:
            self.act = F.relu

    def forward(self, x: Tensor) -> Tensor:
        """x [P, N, in_dim] -> [P, N, out_dim]."""
        low = self.compute_dtype
        x_in = x if low is None else x.to(low)
        h = x_in
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            if self.skip is not None and i == self.skip:
                h = torch.cat([h, x_in], dim=-1)
            if low is not None:
                if i == last:
                    h = h.float()
                else:
                    w, b = w.to(low), b.to(low)
            h = torch.baddbmm(b, h, w)
            if i < last:
                h = self.act(h)
        return h

    def zero_last(self) -> None:
        """Start the last layer at zero so the residual over the body SDF is zero at step 0."""
        with torch.no_grad():
            self.weights[-1].zero_()
            self.biases[-1].zero_()
