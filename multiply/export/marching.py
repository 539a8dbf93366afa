"""Coarse-to-fine marching cubes of the canonical person SDFs, batched over persons.

The SDF is evaluated on a coarse grid; only fine-grid points inside coarse cells that may
contain the surface (|sdf| below the cell diagonal) are evaluated again at full resolution, the
rest is filled by upsampling the coarse values (their sign is all marching cubes needs there).
The largest connected component of each mesh is kept, which removes floaters.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
import trimesh
from skimage.measure import marching_cubes
from torch import Tensor


@dataclass
class ExtractConfig:
    """Mesh extraction resolution."""

    coarse: int = 32
    fine: int = 128
    chunk: int = 65536  # points per person per field call


def _grid_points(lower: Tensor, upper: Tensor, res: int) -> Tensor:
    """[P, res^3, 3] points of a regular grid over each box, x fastest... in (z, y, x) order."""
    t = torch.linspace(0, 1, res, device=lower.device)
    zz, yy, xx = torch.meshgrid(t, t, t, indexing="ij")
    unit = torch.stack([xx, yy, zz], -1).reshape(-1, 3)
    return lower[:, None] + unit[None] * (upper - lower)[:, None]


def _evaluate(sdf_fn: Callable[[Tensor], Tensor], points: Tensor, chunk: int) -> Tensor:
    out = [sdf_fn(part) for part in points.split(chunk, dim=1)]
    return torch.cat(out, dim=1)


@torch.no_grad()
def extract_sdf_grids(sdf_fn: Callable[[Tensor], Tensor], lower: Tensor, upper: Tensor, cfg: ExtractConfig) -> Tensor:
    """SDF grids [P, fine, fine, fine] (z, y, x) over each person's box."""
    P = lower.shape[0]
    coarse = _evaluate(sdf_fn, _grid_points(lower, upper, cfg.coarse), cfg.chunk)
    coarse = coarse.reshape(P, 1, cfg.coarse, cfg.coarse, cfg.coarse)
    fine = F.interpolate(coarse, size=(cfg.fine,) * 3, mode="trilinear", align_corners=True)[:, 0]
    cell = ((upper - lower) / (cfg.coarse - 1)).norm(dim=-1)  # [P]
    near = (coarse.abs() < cell[:, None, None, None, None] * 1.5).float()
    near = F.max_pool3d(near, 3, stride=1, padding=1)
    near = F.interpolate(near, size=(cfg.fine,) * 3, mode="nearest")[:, 0] > 0
    pts = _grid_points(lower, upper, cfg.fine).reshape(P, cfg.fine, cfg.fine, cfg.fine, 3)
    counts = near.reshape(P, -1).sum(1)
    n_max = int(counts.max())
    if n_max == 0:
        return fine
    batch = torch.zeros(P, n_max, 3, device=lower.device)
    for p in range(P):
        batch[p, : counts[p]] = pts[p][near[p]]
    values = _evaluate(sdf_fn, batch, cfg.chunk)
    for p in range(P):
        fine[p][near[p]] = values[p, : counts[p]]
    return fine


def grid_to_mesh(
    grid: np.ndarray, lower: np.ndarray, upper: np.ndarray, keep_fraction: float = 0.02, level: float = 0.0
) -> trimesh.Trimesh:
    """Marching cubes of one (z, y, x) grid at ``level`` -> the main components, in box units.

    The paper keeps only the largest component. We also keep components with at least
    ``keep_fraction`` of its faces: at preview resolution a thin neck or wrist can pinch off,
    and dropping the head would be far worse than keeping it; tiny floaters still go.
    """
    if grid.min() >= level or grid.max() <= level:
        return trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64))
    res = grid.shape[0]
    verts, faces, _, _ = marching_cubes(grid, level=level)
    xyz = verts[:, ::-1] / (res - 1) * (upper - lower) + lower
    # skimage orients faces for a field that increases outwards; flip to outward-facing normals.
    mesh = trimesh.Trimesh(xyz, faces[:, ::-1], process=True)
    parts = mesh.split(only_watertight=False)
    if len(parts) > 1:
        largest = max(len(m.faces) for m in parts)
        mesh = trimesh.util.concatenate([m for m in parts if len(m.faces) >= keep_fraction * largest])
    return mesh
