"""Signed distance to a body mesh, stored on a grid and queried by trilinear interpolation.

The neural person fields are residuals over this SDF, so at step 0 they already represent the
body. Building: unsigned distance from a KD-tree over dense surface samples (error below half
the sample spacing, ~2 mm), sign from ray parity (embree) with a majority vote over three ray
directions, which tolerates small holes. Querying is ``grid_sample`` and differentiable with
respect to the query points; outside the grid the distance to the box is added, so the value
stays a conservative positive distance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
import trimesh
from scipy.spatial import cKDTree
from torch import Tensor


@dataclass
class SDFGridConfig:
    """Resolution and extent of a body SDF grid."""

    resolution: int = 64  # grid points along the longest side; cells are cubic
    padding: float = 0.15  # metres around the mesh bounds
    surface_samples: int = 200_000  # points for the unsigned-distance KD-tree


def signed_distance(mesh: trimesh.Trimesh, points: np.ndarray, samples: int = 200_000) -> np.ndarray:
    """Signed distance (negative inside) of ``points`` [N, 3] to ``mesh``."""
    surface, _ = trimesh.sample.sample_surface_even(mesh, samples, seed=0)
    surface = np.concatenate([surface, mesh.vertices], axis=0)
    # An unbalanced (sliding-midpoint) tree: the same distances, 5x faster to query for grid
    # points far from the surface than the default median-split tree (1.4 -> 0.3 s per body).
    dist, _ = cKDTree(surface, balanced_tree=False, compact_nodes=False).query(points, workers=-1)
    inside = inside_votes(mesh, points) >= 2
    return np.where(inside, -dist, dist)


def inside_votes(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """Number (0..3) of ray directions along which ``points`` are inside by ray parity."""
    votes = np.zeros(len(points), dtype=np.int64)
    dirs = np.array([[0.0, 0.0, 1.0], [0.577, 0.577, -0.577], [-0.6, 0.8, 0.0]])
    intersector = mesh.ray
    for d in dirs:
        d = d / np.linalg.norm(d)
        rays = np.broadcast_to(d, points.shape)
        _, ray_idx, _ = intersector.intersects_location(points, rays, multiple_hits=True)
        counts = np.bincount(ray_idx, minlength=len(points))
        votes += counts % 2
    return votes


class GridSDF(torch.nn.Module):
    """A signed-distance grid over an axis-aligned box, batched over persons ``P``."""

    def __init__(self, grid: Tensor, lower: Tensor, upper: Tensor) -> None:
        super().__init__()
        self.register_buffer("grid", grid)  # [P, 1, D, H, W] (z, y, x order)
        self.register_buffer("lower", lower)  # [P, 3]
        self.register_buffer("upper", upper)  # [P, 3]

    @staticmethod
    def from_meshes(meshes: list[trimesh.Trimesh], config: SDFGridConfig | None = None) -> GridSDF:
        """Build one grid per mesh; all grids share a resolution (boxes differ)."""
        cfg = config or SDFGridConfig()
        grids, lowers, uppers = [], [], []
        extents = [m.bounds[1] - m.bounds[0] + 2 * cfg.padding for m in meshes]
        cell = max(float(e.max()) for e in extents) / (cfg.resolution - 1)
        # Cubic cells; every person's grid has the same shape (the largest box's) for batching.
        dims = np.ceil(np.max(extents, axis=0) / cell).astype(int) + 1
        for mesh in meshes:
            centre = (mesh.bounds[0] + mesh.bounds[1]) / 2
            lo = centre - (dims - 1) * cell / 2
            hi = centre + (dims - 1) * cell / 2
            axes = [np.linspace(lo[k], hi[k], dims[k]) for k in range(3)]
            zz, yy, xx = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
            pts = np.stack([xx, yy, zz], -1).reshape(-1, 3)
            sdf = signed_distance(mesh, pts, cfg.surface_samples)
            grids.append(torch.from_numpy(sdf.reshape(zz.shape)).float())
            lowers.append(torch.from_numpy(lo).float())
            uppers.append(torch.from_numpy(hi).float())
        return GridSDF(torch.stack(grids)[:, None], torch.stack(lowers), torch.stack(uppers))

    def forward(self, points: Tensor) -> Tensor:
        """points [P, N, 3] (one set per person, in that person's canonical space) -> [P, N]."""
        lo, hi = self.lower[:, None], self.upper[:, None]
        norm = (points - lo) / (hi - lo) * 2.0 - 1.0
        grid = norm.reshape(points.shape[0], -1, 1, 1, 3)
        val = F.grid_sample(self.grid, grid, mode="bilinear", padding_mode="border", align_corners=True)
        val = val.reshape(points.shape[0], -1)
        outside = (torch.relu(lo - points) + torch.relu(points - hi)).norm(dim=-1)
        return val + outside
