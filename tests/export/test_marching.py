"""Marching cubes of SDF grids and the coarse-to-fine grid evaluation, on analytic spheres."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from multiply.export.marching import ExtractConfig, _grid_points, extract_sdf_grids, grid_to_mesh

# A non-cubic box with the sphere off-centre, so any axis mix-up moves or squashes the mesh.
LOWER = np.array([-0.5, -0.4, -0.6])
UPPER = np.array([0.6, 0.5, 0.4])
CENTRE = np.array([0.1, -0.05, -0.1])
RADIUS = 0.3


def _sphere_grid(res: int, centre=CENTRE, radius=RADIUS) -> np.ndarray:
    axes = [np.linspace(LOWER[k], UPPER[k], res) for k in range(3)]
    zz, yy, xx = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
    return np.sqrt((xx - centre[0]) ** 2 + (yy - centre[1]) ** 2 + (zz - centre[2]) ** 2) - radius


def test_sphere_mesh_volume_centroid_and_normals():
    mesh = grid_to_mesh(_sphere_grid(64), LOWER, UPPER)
    assert mesh.is_watertight
    assert mesh.volume == pytest.approx(4 / 3 * math.pi * RADIUS**3, rel=0.02)
    np.testing.assert_allclose(mesh.center_mass, CENTRE, atol=2e-3)
    radii = np.linalg.norm(mesh.vertices - CENTRE, axis=1)
    np.testing.assert_allclose(radii, RADIUS, atol=5e-3)
    outward = np.einsum("ij,ij->i", mesh.face_normals, mesh.triangles_center - CENTRE)
    assert (outward > 0).all()


def test_floaters_are_dropped_main_parts_kept_and_empty_grids():
    big = _sphere_grid(96, radius=0.2)
    floater = _sphere_grid(96, centre=np.array([0.45, 0.35, 0.25]), radius=0.025)  # ~1.6% of the area
    mesh = grid_to_mesh(np.minimum(big, floater), LOWER, UPPER)
    assert np.linalg.norm(mesh.vertices - CENTRE, axis=1).max() < 0.22
    # A part with a sizeable share of the largest one (a pinched-off head) is kept.
    head = _sphere_grid(96, centre=np.array([0.45, 0.35, 0.25]), radius=0.08)
    both = grid_to_mesh(np.minimum(big, head), LOWER, UPPER)
    assert len(both.split(only_watertight=False)) == 2
    assert len(grid_to_mesh(np.ones((8, 8, 8)), LOWER, UPPER).faces) == 0
    assert len(grid_to_mesh(-np.ones((8, 8, 8)), LOWER, UPPER).faces) == 0


def test_extract_sdf_grids_matches_dense_near_the_surface():
    centres = torch.tensor([[0.0, 0.0, 0.0], [1.0, 2.0, 0.5]])
    radii = torch.tensor([0.3, 0.2])
    lower = centres - torch.tensor([[0.5, 0.5, 0.5], [0.3, 0.4, 0.35]])
    upper = centres + torch.tensor([[0.5, 0.4, 0.6], [0.3, 0.3, 0.3]])
    calls = []

    def sdf_fn(x: torch.Tensor) -> torch.Tensor:
        calls.append(x.shape[1])
        return (x - centres[:, None]).norm(dim=-1) - radii[:, None]

    cfg = ExtractConfig(coarse=12, fine=40, chunk=5000)
    grids = extract_sdf_grids(sdf_fn, lower, upper, cfg)
    assert grids.shape == (2, 40, 40, 40)
    assert max(calls) <= 5000
    dense = sdf_fn(_grid_points(lower, upper, 40)).reshape(2, 40, 40, 40)
    coarse_diag = ((upper - lower) / (cfg.coarse - 1)).norm(dim=-1)[:, None, None, None]
    near = dense.abs() < coarse_diag
    torch.testing.assert_close(grids[near], dense[near], atol=1e-6, rtol=0)
    assert torch.equal(grids > 0, dense > 0)
    # and the extracted meshes are the spheres
    for p in range(2):
        mesh = grid_to_mesh(grids[p].numpy(), lower[p].numpy(), upper[p].numpy())
        r = np.linalg.norm(mesh.vertices - centres[p].numpy(), axis=1)
        np.testing.assert_allclose(r, radii[p].item(), atol=5e-3)


def test_extraction_level_moves_the_surface_out():
    mesh = grid_to_mesh(_sphere_grid(64), LOWER, UPPER, level=0.02)
    r = np.linalg.norm(np.asarray(mesh.vertices) - CENTRE, axis=1)
    assert r.mean() == pytest.approx(RADIUS + 0.02, abs=1e-3)
