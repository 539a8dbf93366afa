"""Each loss term on tiny tensors with values worked out by hand."""

from __future__ import annotations

import math

import pytest
import torch

from multiply import losses


def test_rgb_l1():
    pred = torch.tensor([[0.0, 0.5, 1.0], [1.0, 1.0, 1.0]])
    target = torch.tensor([[0.5, 0.5, 0.0], [1.0, 0.0, 1.0]])
    assert losses.rgb_l1(pred, target).item() == pytest.approx((0.5 + 0 + 1 + 0 + 1 + 0) / 6)


def test_mask_l1_sums_people_and_averages_rays():
    opacity = torch.tensor([[0.2, 0.7], [0.0, 0.0]])
    masks = torch.tensor([[0, 1], [1, 0]], dtype=torch.bool)
    # ray errors: 0.2 + 0.3 = 0.5 and 1.0
    assert losses.mask_l1(opacity, masks).item() == pytest.approx(0.75)
    assert losses.mask_l1(opacity, masks, torch.tensor([1.0, 0.0])).item() == pytest.approx(0.25)


def test_eikonal():
    grads = torch.tensor([[3.0, 4.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    assert losses.eikonal(grads).item() == pytest.approx((16 + 0 + 1) / 3)


def test_opacity_bce():
    half = torch.tensor([[0.25, 0.25]])
    assert losses.opacity_bce(half).item() == pytest.approx(math.log(2))
    full = torch.tensor([[0.6, 0.6]])  # clamped to 1 - 1e-3
    e = 1e-3
    assert losses.opacity_bce(full).item() == pytest.approx(-(e * math.log(e) + (1 - e) * math.log(1 - e)), rel=1e-4)
    assert losses.opacity_bce(torch.zeros(3, 2)).item() == pytest.approx(losses.opacity_bce(full).item(), rel=1e-4)


def test_in_shape_hinge():
    assert losses.in_shape(torch.tensor([-1.0, 0.5, 0.0, 1.5])).item() == pytest.approx(0.5)


def test_temporal_smoothness():
    pose = torch.zeros(3, 1, 2, 3)
    pose[1, 0, 0, 0] = 1.0  # second difference: 0 - 2 + 0 = -2 on one of 2 joints
    tr = torch.zeros(3, 1, 3)
    tr[:, 0, 2] = torch.tensor([0.0, 1.0, 2.0])  # constant velocity: no acceleration
    assert losses.temporal_smoothness(pose, tr).item() == pytest.approx(4.0 / 2)
    tr[2, 0, 2] = 3.0  # acceleration 1
    assert losses.temporal_smoothness(pose, tr).item() == pytest.approx(2.0 + 1.0)


def test_temporal_smoothness_needs_three_frames():
    pose = torch.ones(2, 1, 2, 3, requires_grad=True)
    value = losses.temporal_smoothness(pose, torch.ones(2, 1, 3))
    assert value.item() == 0.0
    value.backward()  # still part of the graph
    assert torch.equal(pose.grad, torch.zeros_like(pose))


def test_priors():
    init = torch.zeros(2, 1, 2, 3)
    pose = init.clone()
    pose[0, 0, 0] = torch.tensor([1.0, 2.0, 2.0])  # squared norm 9 on one of 4 joints
    assert losses.pose_prior(pose, init).item() == pytest.approx(9 / 4)
    shape = torch.tensor([[0.5, 0.5], [0.8, 0.1]])
    assert losses.shape_prior(shape, torch.full((2, 2), 0.5)).item() == pytest.approx((0 + 0.09 + 0.16) / 2)


def _sphere_samples(n: int = 4000) -> tuple[torch.Tensor, torch.Tensor]:
    """Fibonacci points on the unit sphere, which are also their outward normals."""
    i = torch.arange(n, dtype=torch.float64) + 0.5
    z = 1 - 2 * i / n
    phi = math.pi * (1 + 5**0.5) * i
    r = (1 - z**2).sqrt()
    pts = torch.stack([r * phi.cos(), r * phi.sin(), z], -1).float()
    return pts, pts.clone()


def test_penetration_depth_matches_the_exact_depth_inside_a_sphere():
    from multiply.losses.interperson import penetration_depth

    surface, normals = _sphere_samples()
    gen = torch.Generator().manual_seed(0)
    dirs = torch.nn.functional.normalize(torch.randn(200, 3, generator=gen), dim=-1)
    radii = torch.rand(200, 1, generator=gen) * 0.9 + 0.6  # 0.6 .. 1.5: inside and outside
    points = (dirs * radii)[None].requires_grad_(True)
    depth, nearest = penetration_depth(points, surface[None], normals[None])
    exact = torch.relu(1 - radii[:, 0])  # the oracle: a sphere's penetration depth is 1 - |x|
    assert torch.allclose(depth[0], exact, atol=0.01), (depth[0] - exact).abs().max()
    assert nearest.shape == (1, 200)
    # The gradient pushes an inside point outwards (along -grad), and ignores outside points.
    depth.sum().backward()
    inside = radii[:, 0] < 0.99
    radial = (points.grad[0] * dirs).sum(-1)
    assert bool((radial[inside] < -0.9).all()) and bool((points.grad[0][radii[:, 0] > 1.01] == 0).all())
    # Given indices are reused as they are (no new search).
    again, same = penetration_depth(points.detach(), surface[None], normals[None], nearest)
    assert same is nearest and torch.allclose(again, depth.detach())


def test_temporal_smoothness_joint_weights_scale_each_joint():
    pose = torch.zeros(3, 1, 2, 3)
    pose[1, 0, 0, 0] = 1.0  # acceleration -2 on joint 0 only
    tr = torch.zeros(3, 1, 3)
    weights = torch.tensor([[[0.25, 1.0]]])  # [F - 2, P, J]
    assert losses.temporal_smoothness(pose, tr, weights).item() == pytest.approx(0.25 * 4.0 / 2)
    assert losses.temporal_smoothness(pose, tr, torch.ones(1, 1, 2)).item() == pytest.approx(losses.temporal_smoothness(pose, tr).item())


def test_observed_joint_weights_need_every_keypoint_in_all_three_frames():
    conf = torch.ones(5, 2, 17)  # [F, P, K]
    conf[2, 0, 9] = 0.0  # person 0's left wrist unseen in frame 2
    conf[:, 1, 0] = 0.2  # person 1's nose never confidently seen
    joint_keypoints = [[9], [0, 1], [], [5, 6]]  # elbow-like, head-like, no keypoints, trunk-like
    w = losses.observed_joint_weights(conf, joint_keypoints, observed=0.3)
    assert w.shape == (3, 2, 4)
    # person 0, joint 0: the accelerations centred on frames 1, 2, 3 all use frame 2
    assert w[:, 0, 0].tolist() == [1.0, 1.0, 1.0]
    conf[2, 0, 9] = 1.0
    conf[4, 0, 9] = 0.0  # now only the acceleration centred on frame 3 sees the gap
    w = losses.observed_joint_weights(conf, joint_keypoints, observed=0.3)
    assert w[:, 0, 0].tolist() == pytest.approx([0.3, 0.3, 1.0])
    assert (w[:, 1, 1] == 1.0).all()  # one of its keypoints below the threshold
    assert (w[:, :, 2] == 1.0).all()  # a joint without keypoints keeps the full prior
    assert torch.allclose(w[:, :, 3], torch.tensor(0.3))
    assert losses.observed_joint_weights(conf[:2], joint_keypoints, 0.3).shape == (0, 2, 4)
