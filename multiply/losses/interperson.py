"""Losses between people (paper section 3.5): depth order and interpenetration.

Depth order: where the segmenter says pixel ``x`` belongs to person ``p`` but the rasterised
mesh of another person ``q`` is in front of ``p``'s mesh there, push ``p`` forward / ``q`` back
with ``softplus(d_p(x) - d_q(x))`` on the differentiable rasterised depths.
Interpenetration: vertices of ``p`` that lie inside ``q`` (negative SDF of ``q`` evaluated in
``q``'s canonical space) are pulled to ``q``'s surface with ``relu(-sdf_q)``.
Field overlap: the same idea for the learned surfaces rather than the bodies: a point inside
both ``p``'s and ``q``'s surface costs the shallower of its two penetration depths.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor


def depth_order(depth_p: Tensor, depth_q: Tensor, mask_p: Tensor, visible_q: Tensor) -> Tensor:
    """Mean softplus(d_p - d_q) over pixels segmented as p where q's mesh is rendered in front.

    depth_* [H, W] (inf where the mesh is absent), mask_p [H, W] bool (segmenter says p),
    visible_q [H, W] bool (q is the front-most mesh). Returns 0 when no pixel is wrong.
    """
    wrong = mask_p & visible_q & torch.isfinite(depth_p) & torch.isfinite(depth_q)
    if not bool(wrong.any()):
        return depth_p.new_zeros(())
    return F.softplus(depth_p[wrong] - depth_q[wrong]).mean()


def interpenetration(sdf_of_other: Tensor) -> Tensor:
    """Mean penetration depth relu(-sdf) of one person's vertices inside another person."""
    return torch.relu(-sdf_of_other).mean()


def field_overlap(inside_own: Tensor, inside_other: Tensor) -> Tensor:
    """Mean over points of ``min(depth inside own person, depth inside other person)``.

    Both [N] are penetration depths ``relu(level - sdf)`` (0 outside). The minimum is the depth
    a point would have to move to leave the overlap; its gradient goes to whichever surface it
    is shallower in, so the person that holds the point more firmly keeps it.
    """
    return torch.minimum(inside_own, inside_other).mean()


def penetration_depth(points: Tensor, surface: Tensor, normals: Tensor, nearest: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """Depth [B, N] by which ``points`` [B, N, 3] lie inside a closed surface given by samples.

    ``surface`` [B, M, 3] are points on the other body with outward unit ``normals`` [B, M, 3].
    The signed distance of a point is approximated by ``(x - s) . n`` for its nearest sample
    ``s``: exact on a plane, good to about the sample spacing on a body, and positive (not
    penalised) for a point so deep that its nearest sample lies on the far side, so only
    penetrations up to about half a limb's thickness are seen. The nearest samples are chosen
    without gradient (``nearest`` [B, N] can pass indices from an earlier call, they change
    slowly); the depth is differentiable in both point sets. Returns ``(relu(-signed), nearest)``.
    """
    if nearest is None:
        with torch.no_grad():
            nearest = torch.cdist(points, surface).argmin(-1)
    idx = nearest[..., None].expand(-1, -1, 3)
    s = torch.gather(surface, 1, idx)
    n = torch.gather(normals, 1, idx)
    return torch.relu(-((points - s) * n).sum(-1)), nearest
