"""Order-2 spherical-harmonic shading: the basis, the unshaded start, and what it can represent."""

from __future__ import annotations

import pytest
import torch

from multiply.fields.shading import Shading, ShadingConfig, sh_basis


def _sphere(n: int = 200_000, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.nn.functional.normalize(torch.randn(n, 3, generator=g, dtype=torch.float64), dim=-1)


def test_basis_is_orthonormal_over_the_sphere():
    """Monte-Carlo Gram matrix 4*pi*E[Y_i Y_j] is the identity: the constants are right."""
    Y = sh_basis(_sphere())
    gram = 4 * torch.pi * (Y.T @ Y) / len(Y)
    assert torch.allclose(gram, torch.eye(9, dtype=gram.dtype), atol=0.02)


def test_starts_unshaded_and_none_is_one():
    n = _sphere(100).float()
    assert torch.allclose(Shading(ShadingConfig()).forward(n), torch.ones(100, 3), atol=1e-6)
    off = Shading(ShadingConfig(kind="none"))
    assert not off.enabled and not off.coeffs.requires_grad
    assert torch.equal(off(n), torch.ones(100, 3))
    with pytest.raises(ValueError, match="unknown shading kind"):
        Shading(ShadingConfig(kind="phong"))


def test_represents_a_lambertian_light_with_ambient():
    """ambient + diffuse * max(n.l, 0) (what a distant light gives a matte surface) is fitted by
    the nine coefficients to about 4 % RMS; order 1 alone is clearly worse."""
    n = _sphere(50_000, seed=1)
    light = torch.nn.functional.normalize(torch.tensor([0.4, -0.5, 0.75], dtype=torch.float64), dim=0)
    target = 0.45 + 0.65 * (n @ light).clamp_min(0)
    Y = sh_basis(n)
    coef = torch.linalg.lstsq(Y, target[:, None]).solution
    rms = float(((Y @ coef)[:, 0] - target).pow(2).mean().sqrt())
    rms_order1 = float(((Y[:, :4] @ torch.linalg.lstsq(Y[:, :4], target[:, None]).solution)[:, 0] - target).pow(2).mean().sqrt())
    assert rms < 0.05 * float(target.mean())  # 0.023 of a mean of 0.61
    assert rms_order1 > 2 * rms
    # The module evaluates exactly that fit (same coefficients in every channel).
    shading = Shading(ShadingConfig())
    with torch.no_grad():
        shading.coeffs.copy_(coef.float().expand(9, 3))
    out = shading(n.float())
    assert torch.allclose(out[:, 0], (Y @ coef)[:, 0].float().clamp_min(0.02), atol=1e-5)
    assert torch.equal(out[:, 0], out[:, 2])
