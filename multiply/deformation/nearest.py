"""Nearest-body-vertex lookup for many samples: a voxel grid of precomputed answers.

Inverse skinning asks, for every ray sample, which posed body vertex is nearest. A KD-tree
query per step cost ~60% of a CPU training step; instead, for each (frame, person) we store
the nearest vertex of every cell centre of a 3 cm grid around the posed body, and a sample's
answer is one gather. Grids are rebuilt only when the body has moved by more than
``rebuild_motion`` since they were built (poses change slowly during optimisation). The
answer is exact up to half a cell; the skinning weights it selects vary smoothly, and the
distance is only used for the empty-space cutoff.

A grid is a deterministic function of the vertices it was built from, so the cache's state is
just those vertices per key (``state_dict``): a resumed run that loads them answers, and
rebuilds, exactly as the uninterrupted run would have.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from multiply.deformation.skinning import nearest_vertices


@dataclass
class NearestGridConfig:
    """Voxel-grid nearest-vertex index settings."""

    cell: float = 0.03  # metres
    padding: float = 0.12  # metres beyond the body bounds (>= the deformer cutoff)
    rebuild_motion: float = 0.03  # metres of vertex motion that triggers a rebuild


class VoxelNearest:
    """Nearest posed vertex of one body through a precomputed grid."""

    def __init__(self, vertices: Tensor, config: NearestGridConfig) -> None:
        v = vertices.detach()
        self.vertices = v
        self.cell = config.cell
        self.lower = v.amin(0) - config.padding
        upper = v.amax(0) + config.padding
        self.dims = ((upper - self.lower) / self.cell).ceil().long() + 1
        nx, ny, nz = (int(d) for d in self.dims)
        axes = [self.lower[i] + torch.arange(n, device=v.device, dtype=v.dtype) * self.cell for i, n in enumerate((nx, ny, nz))]
        gx, gy, gz = torch.meshgrid(*axes, indexing="ij")
        centres = torch.stack([gx, gy, gz], -1).reshape(-1, 3)
        # Cells farther than padding + a cell from every vertex only ever answer "beyond the
        # cutoff" (any vertex is farther than the cutoff from any point in them), so the search
        # stops there; they keep vertex 0, whose exact distance ``query`` then reports.
        idx, dist = nearest_vertices(centres, v, max_distance=config.padding + self.cell)
        self.index = idx[:, 0].to(v.device).reshape(nx, ny, nz)
        self.distance = dist[:, 0].to(v.device).reshape(nx, ny, nz)

    def moved(self, vertices: Tensor) -> float:
        """Largest vertex displacement since the grid was built."""
        return float((vertices.detach() - self.vertices).norm(dim=-1).max())

    def query(self, points: Tensor) -> tuple[Tensor, Tensor]:
        """points [N, 3] -> (nearest vertex index [N], distance [N]); outside the grid: inf."""
        cell = ((points.detach() - self.lower) / self.cell).round().long()
        inside = ((cell >= 0) & (cell < self.dims)).all(-1)
        c = cell.clamp(torch.zeros_like(self.dims), self.dims - 1)
        idx = self.index[c[:, 0], c[:, 1], c[:, 2]]
        # Distance to the chosen vertex itself (exact for that vertex).
        dist = (points.detach() - self.vertices[idx]).norm(dim=-1)
        return idx, torch.where(inside, dist, torch.full_like(dist, float("inf")))


class NearestCache:
    """One :class:`VoxelNearest` per (frame, person), rebuilt when the body has moved."""

    def __init__(self, config: NearestGridConfig | None = None) -> None:
        self.config = config or NearestGridConfig()
        self.grids: dict[tuple[int, int], VoxelNearest] = {}
        self.builds = 0

    def clear(self) -> None:
        self.grids.clear()

    def state_dict(self) -> dict[str, object]:
        """The build vertices of every grid: what rebuilds the cache exactly (checkpoints)."""
        keys = sorted(self.grids)
        return {"keys": keys, "vertices": [self.grids[k].vertices.cpu() for k in keys], "builds": self.builds}

    def load_state_dict(self, state: dict[str, object]) -> None:
        """Rebuild the grids from :meth:`state_dict`'s vertices (one build per key)."""
        self.grids = {
            tuple(k): VoxelNearest(v, self.config) for k, v in zip(state["keys"], state["vertices"], strict=True)
        }
        self.builds = int(state["builds"])

    def get(self, frame: int, person: int, vertices: Tensor) -> VoxelNearest:
        key = (frame, person)
        grid = self.grids.get(key)
        if grid is None or grid.moved(vertices) > self.config.rebuild_motion:
            grid = VoxelNearest(vertices, self.config)
            self.grids[key] = grid
            self.builds += 1
        return grid
