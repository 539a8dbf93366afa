"""Inverse skinning by nearest posed vertex, forward skinning of points, nearest-vertex lookups."""

from __future__ import annotations

import pytest
import torch

from multiply.body.anny_body import AnnyBody
from multiply.body.base import canonical_body, canonical_to_posed
from multiply.deformation.nearest import NearestCache, NearestGridConfig, VoxelNearest
from multiply.deformation.skinning import InverseSkinning, forward_skin_points, nearest_vertices


@pytest.fixture(scope="module")
def body() -> AnnyBody:
    return AnnyBody()


def _posed(body: AnnyBody, pose: torch.Tensor):
    shape = body.default_shape()
    canon = canonical_body(body, shape)
    posed = body.forward(shape, pose, torch.tensor([[0.2, -0.1, 0.9]]))
    return canon, canonical_to_posed(canon, posed)


def _pose(seed: int = 0) -> torch.Tensor:
    return 0.3 * torch.randn(1, 21, 3, generator=torch.Generator().manual_seed(seed))


def test_inverse_undoes_forward_skinning(body):
    canon, transforms = _posed(body, _pose())
    cv = canon.vertices[0]
    # k=1: each canonical vertex is posed by its own blended transform.
    posed = forward_skin_points(cv, cv, body.skinning_weights, transforms, k=1)  # [1, V, 3]
    assert (posed[0] - cv).norm(dim=-1).max() > 0.1  # the pose really moves the body
    inverse = InverseSkinning(posed, body.skinning_weights, transforms, cutoff=0.1)
    back, valid = inverse(posed[0], 0)
    assert valid.all()
    assert (back - cv).abs().max() < 1e-4


def test_far_points_are_invalid(body):
    canon, transforms = _posed(body, _pose(1))
    posed = forward_skin_points(canon.vertices[0], canon.vertices[0], body.skinning_weights, transforms, k=1)
    inverse = InverseSkinning(posed, body.skinning_weights, transforms, cutoff=0.1)
    near = posed[0, ::500] + 0.02
    far = posed[0].amax(0) + torch.tensor([[0.3, 0.3, 0.3], [1.0, 0.0, 0.0], [0.0, 0.0, 2.0]])
    _, ok_near = inverse(near, 0)
    _, ok_far = inverse(far, 0)
    assert ok_near.all() and not ok_far.any()


def test_gradient_flows_to_pose(body):
    pose = _pose(2).requires_grad_(True)
    shape = body.default_shape()
    canon = canonical_body(body, shape)
    posed = body.forward(shape, pose, torch.zeros(1, 3))
    inverse = InverseSkinning(posed.vertices, body.skinning_weights, canonical_to_posed(canon, posed), cutoff=0.1)
    pts = posed.vertices[0, ::97].detach() + 0.01
    x, ok = inverse(pts, 0)
    assert ok.all()
    x.sum().backward()
    assert torch.isfinite(pose.grad).all() and pose.grad.abs().sum() > 0


def test_forward_skin_identity_transforms_keep_points(body):
    canon, _ = _posed(body, _pose())
    eye = torch.eye(4).expand(2, 21, 4, 4)
    pts = canon.vertices[0, ::301] + 0.01
    out = forward_skin_points(pts, canon.vertices[0], body.skinning_weights, eye)
    torch.testing.assert_close(out, pts.expand(2, -1, -1), atol=1e-5, rtol=0)


def test_nearest_vertices_cpu_matches_brute_force():
    g = torch.Generator().manual_seed(0)
    verts, pts = torch.randn(300, 3, generator=g), torch.randn(200, 3, generator=g)
    idx, dist = nearest_vertices(pts, verts, k=3)
    d_all = torch.cdist(pts.double(), verts.double())
    best = d_all.topk(3, dim=1, largest=False)
    assert torch.equal(idx, best.indices)
    torch.testing.assert_close(dist, best.values.float(), atol=1e-6, rtol=0)


def test_voxel_nearest_is_close_to_exact():
    g = torch.Generator().manual_seed(1)
    verts = torch.rand(400, 3, generator=g)
    cfg = NearestGridConfig(cell=0.05, padding=0.1)
    grid = VoxelNearest(verts, cfg)
    pts = torch.rand(500, 3, generator=g) * 1.2 - 0.1
    idx, dist = grid.query(pts)
    exact = torch.cdist(pts.double(), verts.double()).min(1).values.float()
    torch.testing.assert_close(dist, (pts - verts[idx]).norm(dim=-1))
    # The cell centre's nearest vertex is at most a cell diagonal farther than the true nearest,
    # wherever the centre has a vertex within padding + cell (the grid's search bound); beyond
    # that the answer only has to stay beyond the cutoff region, which it does.
    half_diag = cfg.cell * 3**0.5 / 2
    bound = cfg.padding + cfg.cell
    near = exact + half_diag <= bound
    assert near.sum() > 100 and (~near).sum() > 10
    assert (dist >= exact - 1e-5).all()
    assert (dist[near] <= exact[near] + cfg.cell * 3**0.5 + 1e-5).all()
    assert (dist[~near] >= bound - half_diag - 1e-5).all()
    _, far = grid.query(torch.tensor([[5.0, 0.0, 0.0]]))
    assert torch.isinf(far).all()


def test_nearest_cache_rebuilds_only_after_motion():
    verts = torch.rand(100, 3, generator=torch.Generator().manual_seed(2))
    cache = NearestCache(NearestGridConfig(cell=0.1, rebuild_motion=0.02))
    first = cache.get(0, 0, verts)
    assert cache.get(0, 0, verts + 0.01) is first and cache.builds == 1
    assert cache.get(0, 0, verts + 0.05) is not first and cache.builds == 2
    cache.get(1, 0, verts)
    assert cache.builds == 3


def test_nearest_cache_state_rebuilds_the_same_grids():
    """A resumed run must answer and rebuild exactly as the uninterrupted one (checkpoints)."""
    gen = torch.Generator().manual_seed(3)
    verts = torch.rand(200, 3, generator=gen)
    cfg = NearestGridConfig(cell=0.05, rebuild_motion=0.02)
    cache = NearestCache(cfg)
    cache.get(0, 0, verts)
    cache.get(2, 1, verts + 0.3)
    restored = NearestCache(cfg)
    restored.load_state_dict(cache.state_dict())
    assert sorted(restored.grids) == [(0, 0), (2, 1)] and restored.builds == cache.builds == 2
    points = torch.rand(500, 3, generator=gen) * 1.4 - 0.2
    for key in cache.grids:
        for a, b in zip(cache.grids[key].query(points), restored.grids[key].query(points), strict=True):
            assert torch.equal(a, b)
    # Staleness is measured from the same build vertices: a small move keeps, a large one rebuilds.
    moved = verts + 0.01
    assert restored.get(0, 0, moved) is restored.grids[0, 0] and restored.builds == 2
    restored.get(0, 0, verts + 0.05)
    assert restored.builds == 3
