"""Forward and inverse linear blend skinning of arbitrary points, by nearest body vertex.

Inverse LBS (posed -> canonical) gives each sample the skinning weights of its nearest *posed*
body vertex (K=1, as in the paper's code); samples farther than ``cutoff`` from the body are
empty space. The per-vertex blended transforms ``T_v = sum_j w_vj M_j`` (``M_j`` canonical ->
posed) and their inverses are computed once per (person, frame) and gathered per sample, so
the cost is one KD-tree query plus a gather; the result is differentiable with respect to the
pose through ``M_j``. Nearest neighbours: scipy's cKDTree on CPU, chunked ``cdist`` on GPU.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree
from torch import Tensor


@dataclass
class DeformerConfig:
    """Inverse-skinning settings."""

    cutoff: float = 0.1  # metres; farther samples are empty space (the official code uses 0.1)
    forward_k: int = 7  # neighbours averaged when posing extracted meshes (the official K=7)


def nearest_vertices(
    points: Tensor, vertices: Tensor, k: int = 1, max_distance: float | None = None
) -> tuple[Tensor, Tensor]:
    """For points [N, 3] the k nearest of vertices [V, 3]: (index [N, k], distance [N, k]).

    With ``max_distance``, points with no vertex that close get index 0 and distance inf
    (on the CPU the KD-tree then prunes early, several times faster for far points).
    """
    if points.device.type == "cpu":
        # Unbalanced: the same answers; a voxel grid's 50k cell centres query in 15 ms, not 42.
        tree = cKDTree(vertices.detach().numpy(), balanced_tree=False, compact_nodes=False)
        bound = np.inf if max_distance is None else max_distance
        dist, idx = tree.query(points.detach().numpy(), k=k, workers=-1, distance_upper_bound=bound)
        dist, idx = np.asarray(dist).reshape(len(points), k), np.asarray(idx).reshape(len(points), k)
        idx = np.where(np.isfinite(dist), idx, 0)
        return torch.from_numpy(idx).long(), torch.from_numpy(dist).to(points.dtype)
    out_i, out_d = [], []
    v = vertices.detach()
    for chunk in points.detach().split(8192):
        d = torch.cdist(chunk, v)
        dist, idx = d.topk(k, dim=1, largest=False)
        if max_distance is not None:
            far = dist > max_distance
            dist, idx = dist.masked_fill(far, float("inf")), idx.masked_fill(far, 0)
        out_i.append(idx)
        out_d.append(dist)
    return torch.cat(out_i), torch.cat(out_d)


def blend_transforms(weights: Tensor, transforms: Tensor) -> Tensor:
    """weights [V, J], transforms [B, J, 4, 4] -> per-vertex affine [B, V, 3, 4]."""
    B, J = transforms.shape[:2]
    flat = transforms[..., :3, :].reshape(B, J, 12)
    return torch.matmul(weights, flat).reshape(B, -1, 3, 4)


def invert_affine(T: Tensor) -> Tensor:
    """[..., 3, 4] affine -> its inverse [..., 3, 4]."""
    Rinv = torch.linalg.inv(T[..., :3])
    t = -(Rinv @ T[..., 3:]).squeeze(-1)
    return torch.cat([Rinv, t.unsqueeze(-1)], dim=-1)


def apply_affine(T: Tensor, x: Tensor) -> Tensor:
    """T [..., 3, 4] applied to x [..., 3]."""
    return (T[..., :3] @ x.unsqueeze(-1)).squeeze(-1) + T[..., 3]


class InverseSkinning:
    """Posed -> canonical mapping for one frame of ``P`` people, built once per step."""

    def __init__(
        self, posed_vertices: Tensor, weights: Tensor, transforms: Tensor, cutoff: float, lookups=None
    ) -> None:
        """posed_vertices [P, V, 3]; weights [V, J]; transforms [P, J, 4, 4] canonical -> posed.

        ``lookups``: optional per-person objects with ``query(points) -> (index [N], dist [N])``
        (e.g. :class:`multiply.deformation.nearest.VoxelNearest`); default an exact KD-tree.
        """
        self.posed = posed_vertices.detach()
        self.cutoff = cutoff
        self.lookups = lookups
        self.inverse = invert_affine(blend_transforms(weights, transforms))  # [P, V, 3, 4]

    def __call__(self, points: Tensor, person: int) -> tuple[Tensor, Tensor]:
        """Posed points [N, 3] of one person -> (canonical [N, 3], valid [N] bool)."""
        canonical, valid, _ = self.map(points, person)
        return canonical, valid

    def map(self, points: Tensor, person: int) -> tuple[Tensor, Tensor, Tensor]:
        """Like calling it, plus the nearest body vertex of each point (index [N] long)."""
        if self.lookups is not None:
            idx, dist = self.lookups[person].query(points)
        else:
            i, d = nearest_vertices(points, self.posed[person])
            idx, dist = i[:, 0].to(points.device), d[:, 0].to(points.device)
        T = self.inverse[person][idx]  # [N, 3, 4]
        return apply_affine(T, points), dist < self.cutoff, idx


def forward_skin_points(
    canonical_points: Tensor, canonical_vertices: Tensor, weights: Tensor, transforms: Tensor, k: int = 7,
    per_batch: Tensor | None = None,
) -> Tensor:
    """Pose canonical points [N, 3] of one person by transforms [B, J, 4, 4] -> [B, N, 3].

    Weights are the inverse-distance average of the ``k`` nearest canonical body vertices, which
    keeps clothing and hair attached smoothly. ``per_batch`` [B, N, 3] poses slightly moved
    copies of the points instead (pose-dependent corrections), skinned with the weights of
    ``canonical_points``.
    """
    idx, dist = nearest_vertices(canonical_points, canonical_vertices, k=k)
    idx, dist = idx.to(canonical_points.device), dist.to(canonical_points.device)
    inv = 1.0 / dist.clamp_min(1e-4)
    w = (weights[idx] * (inv / inv.sum(1, keepdim=True))[..., None]).sum(1)  # [N, J]
    T = blend_transforms(w, transforms)  # [B, N, 3, 4]
    points = canonical_points.unsqueeze(0).expand(T.shape[0], -1, -1) if per_batch is None else per_batch
    return apply_affine(T, points)
