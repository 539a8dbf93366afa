"""Forward kinematics and linear blend skinning shared by the body-model adapters.

Joint frames are world-aligned in the rest pose (the SMPL convention): joint ``j`` rotates by
``R_j`` about its rest position ``J_j``. The global transform is
``G_j = G_parent(j) @ [R_j | J_j - J_parent(j)]`` and the skinning transform that takes rest
points to posed points is ``A_j = G_j @ [I | -J_j]``. Joints are processed level by level of
the kinematic tree, so a forward pass costs ``depth`` batched matmuls, not ``J``.
"""

from __future__ import annotations

import torch
from torch import Tensor

from multiply.body.rotations import axis_angle_to_matrix, rigid


def tree_levels(parents: list[int]) -> list[list[int]]:
    """Group joints by depth in the tree; each level only depends on the previous ones."""
    depth = [0] * len(parents)
    for j, p in enumerate(parents):
        if p >= 0:
            if p >= j:
                raise ValueError("parents must be topologically ordered (parent index < child)")
            depth[j] = depth[p] + 1
    levels: list[list[int]] = [[] for _ in range(max(depth) + 1)]
    for j, d in enumerate(depth):
        levels[d].append(j)
    return levels


def forward_kinematics(
    rest_joints: Tensor, pose: Tensor, parents: list[int], levels: list[list[int]]
) -> tuple[Tensor, Tensor]:
    """Posed joints [B, J, 3] and skinning transforms [B, J, 4, 4] (no global translation)."""
    B, J, _ = rest_joints.shape
    rot = axis_angle_to_matrix(pose)  # [B, J, 3, 3]
    parent_idx = torch.tensor([max(p, 0) for p in parents], device=rest_joints.device)
    offsets = rest_joints - rest_joints[:, parent_idx] * (
        torch.tensor(parents, device=rest_joints.device) >= 0
    ).to(rest_joints.dtype)[None, :, None]
    local = rigid(rot, offsets)  # [B, J, 4, 4]
    glob = [None] * J
    for level in levels:
        idx = torch.tensor(level, device=rest_joints.device)
        if parents[level[0]] < 0:
            g = local[:, idx]
        else:
            par = torch.stack([glob[parents[j]] for j in level], dim=1)
            g = par @ local[:, idx]
        for k, j in enumerate(level):
            glob[j] = g[:, k]
    G = torch.stack(glob, dim=1)  # [B, J, 4, 4]
    posed_joints = G[..., :3, 3]
    # A_j = G_j @ [I | -J_j]  =>  translation part t - R J
    corr = (G[..., :3, :3] @ rest_joints.unsqueeze(-1)).squeeze(-1)
    A = G.clone()
    A[..., :3, 3] = G[..., :3, 3] - corr
    return posed_joints, A


def skin(vertices: Tensor, weights: Tensor, transforms: Tensor) -> Tensor:
    """LBS: vertices [B, V, 3], weights [V, J] (or [B, V, J]), transforms [B, J, 4, 4] -> [B, V, 3]."""
    B, J = transforms.shape[:2]
    flat = transforms[..., :3, :].reshape(B, J, 12)
    per_vertex = (weights @ flat if weights.dim() == 3 else torch.matmul(weights, flat))
    per_vertex = per_vertex.reshape(B, -1, 3, 4)
    return (per_vertex[..., :3] @ vertices.unsqueeze(-1)).squeeze(-1) + per_vertex[..., 3]


def add_translation(transforms: Tensor, translation: Tensor) -> Tensor:
    """Pre-multiply every joint transform [B, J, 4, 4] by a global translation [B, 3]."""
    out = transforms.clone()
    out[..., :3, 3] = out[..., :3, 3] + translation.unsqueeze(1)
    return out


def regressor_moments(regressor: Tensor, weights: Tensor) -> tuple[Tensor, Tensor]:
    """What a linear keypoint regressor [K, V] needs of a skinned mesh: its support (the
    vertices it reads, [S]) and ``r_kv w_vj`` over that support [K, S, J].

    Skinning is linear in the joint transforms, so regressed keypoints are
    ``kp_k = sum_j A_j @ M_kj`` with moments ``M_kj = sum_v r_kv w_vj [x_v; 1]``
    (:func:`keypoint_moments`): per shape a [K, J, 4] table replaces skinning the support's
    vertices in every frame (8,241 vertices for Anny's COCO-17 regressor). Exact for a model
    without pose-dependent blendshapes (Anny); for one with them (SMPL) it leaves them out.
    """
    support = (regressor.abs() > 0).any(0).nonzero()[:, 0]
    return support, regressor[:, support, None] * weights[support][None]


def keypoint_moments(rw: Tensor, rest_support: Tensor) -> Tensor:
    """Moments [P, K, J, 3] of the rest vertices of the support [P, S, 3] (the ``x_v`` part;
    the ``1`` part is ``rw.sum(1)``, shape-independent)."""
    return torch.einsum("ksj,psc->pkjc", rw.to(rest_support), rest_support)


def keypoints_from_transforms(moments: Tensor, rw_sum: Tensor, transforms: Tensor) -> Tensor:
    """Regressed keypoints [..., K, 3] from moments [..., K, J, 3], ``rw.sum(1)`` [K, J] and
    skinning transforms [..., J, 4, 4] (translation included): the same points as skinning the
    support and applying the regressor, without the per-vertex work."""
    R, t = transforms[..., :3, :3], transforms[..., :3, 3]
    return torch.einsum("...jrc,...kjc->...kr", R, moments) + torch.einsum("...jr,kj->...kr", t, rw_sum.to(t))
