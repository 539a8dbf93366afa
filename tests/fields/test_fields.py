"""Encodings, batched MLPs, person fields over a body SDF, Laplace density and the background."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from multiply.body.sdf import GridSDF
from multiply.fields.background import BackgroundConfig, BackgroundField
from multiply.fields.density import LaplaceDensity, silhouette_level
from multiply.fields.encoding import BatchedMLP, Fourier, TriPlane
from multiply.fields.person import PersonFieldConfig, PersonFields

CENTRES = torch.tensor([[0.0, 0.0, 0.0], [0.2, -0.1, 0.1]])
RADII = torch.tensor([0.3, 0.25])


def _sphere_grid(res: int = 48) -> GridSDF:
    """Analytic sphere SDFs sampled on (z, y, x) grids over [-0.6, 0.6]^3 (one per person)."""
    lower = torch.full((2, 3), -0.6)
    upper = torch.full((2, 3), 0.6)
    t = torch.linspace(-0.6, 0.6, res)
    zz, yy, xx = torch.meshgrid(t, t, t, indexing="ij")
    pts = torch.stack([xx, yy, zz], -1)
    grids = [(pts - c).norm(dim=-1) - r for c, r in zip(CENTRES, RADII, strict=True)]
    return GridSDF(torch.stack(grids)[:, None], lower, upper)


def _points(n: int, seed: int = 0, scale: float = 0.45) -> torch.Tensor:
    return (torch.rand(2, n, 3, generator=torch.Generator().manual_seed(seed)) * 2 - 1) * scale


def test_triplane_shape_and_axis_layout():
    torch.manual_seed(0)
    tp = TriPlane(persons=2, channels=3, resolution=16)
    assert tp(torch.zeros(2, 5, 3)).shape == (2, 5, 3)
    ramp = torch.linspace(-1, 1, 16)
    with torch.no_grad():
        tp.planes.zero_()
        tp.planes[0 * 3 + 0, 0] = ramp[None, :]  # person 0, xy plane, width axis = x
        tp.planes[0 * 3 + 2, 1] = ramp[:, None]  # person 0, yz plane, height axis = z
        tp.planes[1 * 3 + 1, 2] = ramp[None, :]  # person 1, xz plane, width axis = x
    x = torch.rand(2, 50, 3, generator=torch.Generator().manual_seed(1)) * 2 - 1
    out = tp(x)
    torch.testing.assert_close(out[0], torch.stack([x[0, :, 0], x[0, :, 2], torch.zeros(50)], -1), atol=1e-5, rtol=0)
    torch.testing.assert_close(out[1], torch.stack([torch.zeros(50), torch.zeros(50), x[1, :, 0]], -1), atol=1e-5, rtol=0)


def test_triplane_persons_are_independent():
    torch.manual_seed(0)
    tp = TriPlane(persons=2, channels=4, resolution=16, init_std=0.1)
    x = torch.rand(2, 30, 3) * 2 - 1
    tp(x)[0].sum().backward()
    assert tp.planes.grad[:3].abs().sum() > 0
    assert tp.planes.grad[3:].abs().sum() == 0
    assert tp.tv_loss() > 0
    with torch.no_grad():
        tp.planes.fill_(0.7)
    assert tp.tv_loss() == 0


def test_fourier_values():
    enc = Fourier(2, in_dim=1)
    out = enc(torch.tensor([[0.25]]))
    expected = [0.25, math.sin(math.pi / 4), math.sin(math.pi / 2), math.cos(math.pi / 4), math.cos(math.pi / 2)]
    assert enc.out_dim == 5
    torch.testing.assert_close(out[0], torch.tensor(expected), atol=1e-6, rtol=0)


@pytest.mark.parametrize("activation,skip", [("relu", None), ("relu", 2), ("softplus", 1)])
def test_batched_mlp_matches_per_person_linear(activation, skip):
    torch.manual_seed(0)
    mlp = BatchedMLP(3, in_dim=5, hidden=8, layers=3, out_dim=2, activation=activation, skip=skip)
    with torch.no_grad():
        for b in mlp.biases:
            b.normal_()
    x = torch.randn(3, 7, 5)
    act = (lambda t: F.softplus(t, beta=100.0)) if activation == "softplus" else F.relu
    for p in range(3):
        h = x[p]
        for i, (w, b) in enumerate(zip(mlp.weights, mlp.biases, strict=True)):
            if skip is not None and i == skip:
                h = torch.cat([h, x[p]], -1)
            h = F.linear(h, w[p].T, b[p, 0])
            if i < len(mlp.weights) - 1:
                h = act(h)
        torch.testing.assert_close(mlp(x)[p], h, atol=1e-5, rtol=1e-5)
    mlp.zero_last()
    assert mlp(x).abs().max() == 0


@pytest.mark.parametrize("skip", [None, 1])
def test_batched_mlp_in_bfloat16_keeps_float32_parameters_output_and_gradients(skip):
    torch.manual_seed(0)
    mlp = BatchedMLP(2, in_dim=6, hidden=32, layers=2, out_dim=3, skip=skip)
    with torch.no_grad():
        mlp.weights[-1].normal_(0, 0.2)
    x = torch.randn(2, 50, 6)
    ref = mlp(x)
    (g_ref,) = torch.autograd.grad(ref.square().sum(), mlp.weights[0])
    mlp.compute_dtype = torch.bfloat16
    low = mlp(x)
    (g_low,) = torch.autograd.grad(low.square().sum(), mlp.weights[0])
    assert low.dtype == torch.float32 and g_low.dtype == torch.float32
    assert (low - ref).abs().max() < 0.02 * ref.abs().max()  # bfloat16 keeps 8 bits
    assert (low - ref).abs().max() > 0  # it really ran in bfloat16
    assert (g_low - g_ref).norm() < 0.05 * g_ref.norm()


@pytest.mark.parametrize("kind", ["triplane", "mlp"])
def test_person_fields_start_at_the_body_sdf(kind):
    torch.manual_seed(0)
    body = _sphere_grid()
    cfg = PersonFieldConfig(kind=kind, resolution=16, channels=4, hidden=16, appearance_dim=2)
    fields = PersonFields(cfg, body, CENTRES - 0.5, CENTRES + 0.5, frames=3)
    x = _points(100)
    torch.testing.assert_close(fields.sdf(x), body(x), atol=0, rtol=0)
    out = fields(x, frame=2)
    assert out.rgb.shape == (2, 100, 3) and (out.rgb >= 0).all() and (out.rgb <= 1).all()
    assert fields.appearance.shape == (3, 2)


def _decoders_random(fields: PersonFields) -> None:
    """Give the zero-initialised last layers small random weights (a field part-way trained)."""
    with torch.no_grad():
        for mlp in (fields.geometry, fields.colour):
            mlp.weights[-1].normal_(0, 0.1)


@pytest.mark.parametrize("kind", ["triplane", "mlp"])
def test_pose_code_conditions_the_sdf_and_is_zero_at_the_canonical_pose(kind):
    torch.manual_seed(0)
    cfg = PersonFieldConfig(kind=kind, resolution=16, channels=4, hidden=16, pose_dim=3)
    fields = PersonFields(cfg, _sphere_grid(), CENTRES - 0.5, CENTRES + 0.5, joints=5)
    x = _points(80)
    torch.testing.assert_close(fields.sdf(x, fields.pose_code(torch.randn(2, 4, 3))), fields.sdf(x))  # last layer 0
    _decoders_random(fields)
    zero = fields.pose_code(torch.zeros(2, 4, 3))
    assert zero.shape == (2, 3) and zero.abs().max() == 0
    torch.testing.assert_close(fields.sdf(x, zero), fields.sdf(x))  # None is the canonical pose
    bent = fields.pose_code(torch.full((2, 4, 3), 0.3))
    assert (fields.sdf(x, bent) - fields.sdf(x)).abs().mean() > 1e-5  # 3e-4 (mlp) to 1e-2 (triplane)
    fields(x, code=bent).rgb.sum().backward()  # the colour sees the geometry features
    assert fields.pose_map.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="joint count"):
        PersonFields(cfg, _sphere_grid(), CENTRES - 0.5, CENTRES + 0.5)


def test_appearance_latent_is_per_frame_and_its_mean_by_default():
    torch.manual_seed(0)
    cfg = PersonFieldConfig(resolution=16, channels=4, hidden=16, appearance_dim=2)
    fields = PersonFields(cfg, _sphere_grid(), CENTRES - 0.5, CENTRES + 0.5, frames=2)
    _decoders_random(fields)
    x = _points(60)
    with torch.no_grad():
        fields.appearance.copy_(torch.tensor([[1.0, -1.0], [3.0, 1.0]]))
    a, b = fields(x, frame=0).rgb, fields(x, frame=1).rgb
    assert (a - b).abs().mean() > 1e-3  # 6e-3
    with torch.no_grad():
        fields.appearance.copy_(torch.tensor([[2.0, 0.0], [2.0, 0.0]]))  # the mean of the two above
    mean_latent = fields(x, frame=0).rgb
    with torch.no_grad():
        fields.appearance.copy_(torch.tensor([[1.0, -1.0], [3.0, 1.0]]))
    torch.testing.assert_close(fields(x).rgb, mean_latent)


def test_residual_is_bounded_by_its_scale():
    torch.manual_seed(0)
    body = _sphere_grid()
    fields = PersonFields(PersonFieldConfig(resolution=16, channels=4, hidden=16), body, CENTRES - 0.5, CENTRES + 0.5)
    with torch.no_grad():
        fields.geometry.biases[-1][..., 0] = 100.0
    x = _points(50)
    torch.testing.assert_close(fields.sdf(x) - body(x), torch.full((2, 50), 0.1), atol=1e-5, rtol=0)


def test_sdf_gradient_matches_autograd_and_the_sphere_normal():
    torch.manual_seed(0)
    body = _sphere_grid(res=64)
    fields = PersonFields(PersonFieldConfig(resolution=16, channels=4, hidden=16), body, CENTRES - 0.5, CENTRES + 0.5)
    x = CENTRES[:, None] + F.normalize(torch.randn(2, 200, 3), dim=-1) * (RADII[:, None, None] + 0.05)
    fd = fields.sdf_gradient(x)
    xg = x.clone().requires_grad_(True)
    (ag,) = torch.autograd.grad(fields.sdf(xg).sum(), xg)
    # The grid is piecewise trilinear: differences only where the stencil straddles a cell face.
    assert (fd - ag).abs().mean() < 0.02
    normal = F.normalize(x - CENTRES[:, None], dim=-1)
    assert (fd - normal).norm(dim=-1).mean() < 0.05


@torch.no_grad()
def test_laplace_density():
    dens = LaplaceDensity(beta_init=0.1, beta_min=1e-3)
    assert float(dens.beta) == pytest.approx(0.1)
    s = torch.linspace(-1, 1, 201)
    sigma = dens(s)
    assert (sigma[1:] <= sigma[:-1]).all() and (sigma[1:] < sigma[:-1]).sum() > 150
    assert float(dens(torch.tensor(0.0))) == pytest.approx(0.5 / 0.1)
    assert float(dens(torch.tensor(0.1))) == pytest.approx(0.5 * math.exp(-1) / 0.1, rel=1e-5)
    assert float(dens(torch.tensor(-0.1))) == pytest.approx((1 - 0.5 * math.exp(-1)) / 0.1, rel=1e-5)
    assert float(dens(torch.tensor(-5.0))) == pytest.approx(1 / 0.1, rel=1e-5)


def _camera_rays(look: torch.Tensor, n: int = 7, fov: float = 0.6) -> tuple[torch.Tensor, torch.Tensor]:
    """Rays from a point near the origin fanning out around ``look`` (a pinhole without a camera)."""
    look = F.normalize(look, dim=0)
    up = torch.tensor([0.0, 0.0, 1.0])
    right = F.normalize(torch.linalg.cross(look, up), dim=0)
    up = torch.linalg.cross(right, look)
    s = torch.linspace(-fov / 2, fov / 2, n)
    a, b = torch.meshgrid(s, s, indexing="ij")
    dirs = F.normalize(look + a.reshape(-1, 1) * right + b.reshape(-1, 1) * up, dim=-1)
    return torch.tensor([0.1, -0.2, 0.05]).expand_as(dirs), dirs


def _exit_window(origins, dirs, radius, bounds):
    """Normalised (az, el) where the rays leave the sphere, in the field's window coordinates."""
    b = (origins * dirs).sum(-1)
    t = -b + torch.sqrt(b * b - ((origins * origins).sum(-1) - radius**2))
    d = F.normalize(origins + t[:, None] * dirs, dim=-1)
    az = torch.remainder(torch.atan2(d[:, 1], d[:, 0]) / math.pi - bounds[4] + 1, 2) - 1
    return (az - bounds[0]) / (bounds[1] - bounds[0]) * 2 - 1, (d[:, 2] - bounds[2]) / (bounds[3] - bounds[2]) * 2 - 1


@pytest.mark.parametrize("look", [(0.0, 1.0, 0.1), (-1.0, 0.02, 0.0)])  # the second straddles az = +-pi
def test_background_view_bounds_contain_the_rays(look):
    origins, dirs = _camera_rays(torch.tensor(look))
    bounds = BackgroundField.view_bounds_for(origins, dirs, radius=5.0)
    az, el = _exit_window(origins, dirs, 5.0, bounds)
    assert (az.abs() <= 1).all() and (el.abs() <= 1).all()
    assert bounds[1] - bounds[0] < 0.5  # a ~35 degree fan covers ~0.2 of the azimuth range


def test_background_output_and_static_camera():
    torch.manual_seed(0)
    origins, dirs = _camera_rays(torch.tensor([0.0, 1.0, 0.0]))
    bounds = BackgroundField.view_bounds_for(origins, dirs, radius=5.0)
    bg = BackgroundField(BackgroundConfig(channels=4, resolution=16, hidden=16, samples=6, latent_dim=3), 5.0, 2, bounds)
    R = len(dirs)
    a = bg(origins, dirs, torch.zeros(R, dtype=torch.long))
    b = bg(origins, dirs, torch.ones(R, dtype=torch.long))
    assert a.shape == (R, 3) and (a >= 0).all() and (a <= 1).all()
    torch.testing.assert_close(a, b)  # same rays, zero latents: same colour in every frame
    with torch.no_grad():
        bg.latent[1] = 3.0
    assert not torch.allclose(bg(origins, dirs, torch.ones(R, dtype=torch.long)), a)
    torch.testing.assert_close(bg(origins, dirs, torch.zeros(R, dtype=torch.long)), a)


@pytest.mark.parametrize("beta", [0.001, 0.002, 0.005])
@pytest.mark.parametrize("radius", [0.04, 0.1])
def test_silhouette_level_is_where_a_grazing_ray_is_half_opaque(beta, radius):
    """Oracle: the opacity of a ray passing a cylinder of ``radius`` at distance d, by dense
    quadrature of the real Laplace density; silhouette_level with the true radius must land
    within 0.05 beta of the d where it is one half, with the typical 5 cm within half a beta."""
    density = LaplaceDensity(beta_init=beta, beta_min=1e-5)
    t = torch.linspace(-0.3, 0.3, 200_001, dtype=torch.float64)

    @torch.no_grad()
    def opacity(d: float) -> float:
        sdf = torch.sqrt((radius + d) ** 2 + t**2) - radius
        tau = (density(sdf.float()).double() * (t[1] - t[0])).sum()
        return float(1 - torch.exp(-tau))

    lo, hi = 0.0, 20 * beta  # opacity falls with d: bisect for one half
    for _ in range(50):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if opacity(mid) > 0.5 else (lo, mid)
    assert silhouette_level(beta, radius) == pytest.approx(lo, abs=0.05 * beta)
    assert silhouette_level(beta, 0.05) == pytest.approx(lo, abs=0.5 * beta)  # log(r): 4-10 cm is half a beta
