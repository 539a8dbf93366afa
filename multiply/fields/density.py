"""SDF -> volume density (VolSDF's Laplace CDF) with a learnable, lower-bounded beta."""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn


class LaplaceDensity(nn.Module):
    """``sigma(s) = (1/beta) * Psi(-s)``, ``Psi`` the CDF of a zero-mean Laplace of scale ``beta``."""

    def __init__(self, beta_init: float = 0.1, beta_min: float = 1e-4) -> None:
        super().__init__()
        self.beta_min = beta_min
        self.raw = nn.Parameter(torch.tensor(float(beta_init) - beta_min))

    @property
    def beta(self) -> Tensor:
        return self.raw.abs() + self.beta_min

    def forward(self, sdf: Tensor) -> Tensor:
        beta = self.beta
        return (0.5 + 0.5 * torch.sign(sdf) * torch.expm1(-sdf.abs() / beta)) / beta


def silhouette_level(beta: float, radius: float) -> float:
    """SDF level (m) whose iso-surface is the silhouette a volume renderer of scale ``beta`` draws.

    The masks train the rendered opacity, and with VolSDF's density
    ``sigma(s) = exp(-s / beta) / (2 beta)`` outside the surface a ray that passes at distance
    ``d`` from a part of curvature radius ``r`` (so ``s(t) ~ d + t^2 / 2(r + d)``) collects the
    optical depth ``tau = (1/2) sqrt(2 pi (r + d) / beta) exp(-d / beta)``. Its opacity is one
    half at ``tau = ln 2``, so the rendered silhouette lies
    ``d = beta ln(sqrt(2 pi (r + d) / beta) / (2 ln 2))`` (solved by fixed point) outside the
    zero level set, about 2.5 beta for a limb. Extracting at level 0 therefore gave meshes that
    rasterise smaller than the masks the fields were trained on (2-person hug with the true
    poses: 94 % mask recall; pushing the meshes out by 5 mm raised V-IoU 0.81 -> 0.83). The
    dependence on ``r`` is logarithmic (4 to 10 cm moves the level by half a beta), so one
    typical radius serves every part. Along a ray that meets a surface head-on opacity reaches
    one half within a fraction of ``beta`` of the zero level, so the visible depth moves out by
    about the level.
    """
    d = 0.0
    for _ in range(8):  # converges in a few steps: the right side grows like log(d)
        d = beta * max(0.0, math.log(math.sqrt(2 * math.pi * (radius + d) / beta) / (2 * math.log(2))))
    return d
