"""Scene lighting as a smooth function of the world-space surface normal (diffuse shading).

A person's colour in a video is albedo times the light reaching the surface. A colour field in
canonical space alone has to bake that light into the albedo: a surface that turns away from
the light as the person moves cannot change brightness, and the side the camera never sees
inherits the lit side's brightness. Here a sample's colour is ``albedo(x_canonical) *
S(n_world)``, where ``n_world`` is the posed body surface normal nearest the sample and ``S`` is
the irradiance of distant lighting on a Lambertian surface written as real spherical harmonics
up to order 2 (nine coefficients per colour channel; Ramamoorthi & Hanrahan 2001 show they
carry about 99 % of any distant light's irradiance). One ``S`` per scene: all people stand in
the same light. It starts at ``S = 1``, i.e. the plain colour field.

Why the body normal, not the field's: the nearest posed body vertex is already known for every
sample (inverse skinning looks it up), so the shading costs one gather; the field's own normal
would need the SDF's gradient at every sample (six more field evaluations, or double backward).
The body normal depends on the pose, so the shading also gives the poses a gradient: a limb
that turns towards or away from the light changes its brightness.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

# Real SH normalisation constants for l = 0, 1, 2 (the order of ``sh_basis``'s columns).
_C0 = 0.28209479177387814
_C1 = 0.4886025119029199
_C2 = (1.0925484305920792, 0.31539156525252005, 0.5462742152960396)


@dataclass
class ShadingConfig:
    """Diffuse scene lighting (``kind`` "sh2": order-2 spherical harmonics; "none": off)."""

    kind: str = "sh2"
    min_shading: float = 0.02  # floor on S: irradiance is never negative


def sh_basis(n: Tensor) -> Tensor:
    """Real spherical harmonics up to order 2 of unit vectors n [..., 3] -> [..., 9]."""
    x, y, z = n.unbind(-1)
    one = torch.ones_like(x)
    return torch.stack(
        [
            _C0 * one,
            _C1 * y, _C1 * z, _C1 * x,
            _C2[0] * x * y, _C2[0] * y * z, _C2[1] * (3 * z * z - 1), _C2[0] * x * z, _C2[2] * (x * x - y * y),
        ],
        dim=-1,
    )


class Shading(nn.Module):
    """``S(n)`` [..., 3]: RGB irradiance on a surface with unit normal ``n`` (world space)."""

    def __init__(self, config: ShadingConfig) -> None:
        super().__init__()
        if config.kind not in ("sh2", "none"):
            raise ValueError(f"unknown shading kind {config.kind!r}; use 'sh2' or 'none'")
        self.config = config
        coeffs = torch.zeros(9, 3)
        coeffs[0] = 1.0 / _C0  # S = 1 everywhere: the unshaded colour field
        self.coeffs = nn.Parameter(coeffs, requires_grad=config.kind == "sh2")

    @property
    def enabled(self) -> bool:
        return self.config.kind == "sh2"

    def forward(self, normals: Tensor) -> Tensor:
        if not self.enabled:
            return torch.ones(*normals.shape[:-1], 3, dtype=normals.dtype, device=normals.device)
        return (sh_basis(normals) @ self.coeffs).clamp_min(self.config.min_shading)
