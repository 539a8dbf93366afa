"""Inter-person refinement steps: depth order and interpenetration on the posed meshes.

Run as dedicated stages (``Stage(mode="contact")``), as the official schedule does at two
points of training: each step takes one frame, rasterises the posed bodies (differentiable
depth), and penalises depth-order violations against the current segmentation and vertices of
one person inside another (evaluated with the other person's learned SDF in its canonical
space, against the level its surface is drawn and exported at). Only body parameters are updated.

:func:`overlap_term` is the rendering stages' counterpart for the learned surfaces: the
bodies may be apart while the fields, free where no ray sees them, grow into each other.
"""

from __future__ import annotations

import torch
from torch import Tensor

from multiply import losses
from multiply.losses.interperson import depth_order, field_overlap, interpenetration
from multiply.rendering.raster import interpolate, rasterize
from multiply.training.data import SceneData
from multiply.training.model import FrameState, LayeredScene


def contact_terms(
    scene: LayeredScene, data: SceneData, frames: list[int], generator: torch.Generator, vertices: int = 2048,
) -> dict[str, Tensor]:
    """Depth-order and interpenetration terms, averaged over ``frames``, with the bodies'
    temporal and pose priors (differentiable w.r.t. the bodies)."""
    order, pen = zip(*(_frame_terms(scene, data, f, generator, vertices) for f in frames), strict=True)
    b = scene.bodies
    return {
        "depth_order": torch.stack(order).mean(),
        "interpenetration": torch.stack(pen).mean(),
        "temporal": losses.temporal_smoothness(b.pose, b.translation),
        "pose_prior": losses.pose_prior(b.pose, b.init_pose),
    }


def _frame_terms(scene: LayeredScene, data: SceneData, frame: int, generator: torch.Generator, vertices: int) -> tuple[Tensor, Tensor]:
    """(depth order, interpenetration) of one frame, summed over ordered pairs of people."""
    state = scene.frame_state(frame)
    body = state.body
    P = body.vertices.shape[0]
    cam = data.cameras[frame].to(body.vertices.device)
    faces = scene.bodies.body.faces
    verts = [body.vertices[p] for p in range(P)]
    joint = rasterize([v.detach() for v in verts], [faces] * P, cam)
    depths = []
    for p in range(P):
        frags = rasterize([verts[p].detach()], [faces], cam)
        d = interpolate(frags, [verts[p]], [faces], cam, None)[..., 0]
        depths.append(torch.where(frags.mask, d, torch.full_like(d, float("inf"))))
    sam = data.masks[frame].to(body.vertices.device)
    zero = body.vertices.new_zeros(())
    order, pen = zero, zero
    level = scene.surface_level()  # the other person's surface as rendered and exported
    for p in range(P):
        for q in range(P):
            if p == q:
                continue
            order = order + depth_order(depths[p], depths[q], sam[p], joint.instance == q)
            idx = torch.randint(verts[p].shape[0], (vertices,), generator=generator).to(body.vertices.device)
            x_c, ok = state.inverse(verts[p][idx], q)
            pts = torch.zeros(P, vertices, 3, device=x_c.device, dtype=x_c.dtype)
            pts = pts.index_copy(0, torch.tensor([q], device=x_c.device), x_c[None])
            sdf = scene.fields.sdf(pts, state.pose_code)[q]
            pen = pen + interpenetration(torch.where(ok, sdf - level, torch.ones_like(sdf)))
    return order, pen


def overlap_term(scene: LayeredScene, state: FrameState, generator: torch.Generator, points: int = 512, spread: float = 0.03) -> Tensor:
    """Overlap of the learned surfaces in one frame: probe points around each person's posed
    body (``points`` vertices each, Gaussian offsets of ``spread`` metres), every person's SDF
    at every probe (one batched field call), and :func:`field_overlap` of each probe's own
    person against each other person, summed over ordered pairs. Differentiable w.r.t. the
    fields and, through inverse skinning, the poses; the probes themselves are fixed."""
    verts = state.body.vertices.detach()
    P, V, _ = verts.shape
    if P < 2:
        return verts.new_zeros(())
    idx = torch.randint(V, (P, points), generator=generator).to(verts.device)
    noise = torch.randn(P, points, 3, generator=generator).to(verts) * spread
    probes = (torch.gather(verts, 1, idx[..., None].expand(-1, -1, 3)) + noise).reshape(P * points, 3)
    canon, valid = zip(*(state.inverse(probes, q) for q in range(P)), strict=True)
    sdf = scene.fields.sdf(torch.stack(canon), state.pose_code)  # [P (field), P * points]
    depth = torch.where(torch.stack(valid), torch.relu(scene.surface_level() - sdf), torch.zeros_like(sdf))
    depth = depth.reshape(P, P, points)  # [field q, probes of p, point]
    total = verts.new_zeros(())
    for p in range(P):
        for q in range(P):
            if q != p:
                total = total + field_overlap(depth[p, p], depth[q, p])
    return total
