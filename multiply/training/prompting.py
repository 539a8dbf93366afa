"""Progressive prompting and confidence (paper sections 3.3 and 3.4).

``refreshes`` times during training (after the warm-up, then evenly spaced: :func:`refresh_steps`) the current people are meshed, posed to every frame and
rasterised with occlusion between them (M_mesh); the segmenter is prompted with those masks,
boxes, positive points (the person's projected keypoints inside its own mask and outside the
others') and negative points (the other people's keypoints outside its mask); its masks
(M_sam) replace the mask supervision. Early prompts come from the posed body meshes, later
ones (after ``learned_after`` of training) from the learned meshes. A frame's confidence is the
mean over people of IoU(M_mesh, M_sam); frames below the median are unreliable and are used
for pose updates only.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from multiply.deformation.skinning import forward_skin_points
from multiply.export.marching import ExtractConfig, extract_sdf_grids, grid_to_mesh
from multiply.fields.person import PersonFields
from multiply.rendering.raster import rasterize
from multiply.segmentation import Prompts, segment_people
from multiply.segmentation.contact_lines import ContactLineConfig
from multiply.segmentation.plate import BackgroundPlate, PlateConfig, cameras_static
from multiply.training.bodies import BodyParams
from multiply.training.data import SceneData
from multiply.training.model import LayeredScene
from multiply.training.schedule import Schedule


@dataclass
class PromptingConfig:
    """When and how the segmenter is re-prompted."""

    # Re-prompting rounds during training (0: never). A count, not a period, so that a preset
    # with more steps does not silently pay for more rounds: each round meshes and segments
    # every frame (about 8 s on the 2-person preview hug).
    refreshes: int = 3
    learned_after: float = 0.2  # fraction of training after which prompts use the learned meshes
    extract: ExtractConfig = field(default_factory=lambda: ExtractConfig(coarse=24, fine=64))
    keypoint_margin: int = 2  # px a keypoint must lie inside its own mask to be a positive point
    # A frame whose confidence reaches this is reliable even below the median (None: the
    # median alone, as in the paper), so good masks everywhere freeze no frame's fields.
    reliable_iou: float | None = None
    # Static cameras: a background plate from the frames' uncovered pixels as a segmenter cue.
    plate: PlateConfig = field(default_factory=PlateConfig)
    # Where two people's masks meet, the line is moved onto colour evidence after the overlaps
    # are resolved (multiply.segmentation.contact_lines; rounds=0: off).
    contact_lines: ContactLineConfig = field(default_factory=ContactLineConfig)


@dataclass
class Refresh:
    """One re-prompting round."""

    step: int
    source: str  # "body", "learned", or "final" (prompted by the exported meshes, after training)
    confidence: list[float]  # per frame
    threshold: float
    reliable: int
    plate_frames: int = 0  # frames whose prompts carried the background-plate cue


def frame_meshes(
    bodies: BodyParams, fields: PersonFields | None, source: str, cfg: ExtractConfig, level: float = 0.0
) -> list[list[tuple[torch.Tensor, torch.Tensor]]]:
    """Per frame, per person (vertices, faces) of the posed body or posed learned meshes (the
    learned ones extracted at SDF ``level``, see :meth:`LayeredScene.surface_level`)."""
    with torch.no_grad():
        posed = bodies.posed_all()
    F, P = bodies.frames, bodies.persons
    faces = bodies.body.faces
    verts = posed.vertices.reshape(F, P, -1, 3)
    if source == "body" or fields is None:
        return [[(verts[f, p].cpu(), faces.cpu()) for p in range(P)] for f in range(F)]
    f_ = fields
    with torch.no_grad():
        grids = extract_sdf_grids(f_.sdf, f_.box_lower, f_.box_upper, cfg).cpu().numpy()
        canon = bodies.canonical()
        transforms = bodies.canonical_to_posed_all(posed)
        out: list[list] = [[None] * P for _ in range(F)]
        for p in range(P):
            mesh = grid_to_mesh(grids[p], f_.box_lower[p].cpu().numpy(), f_.box_upper[p].cpu().numpy(), level=level)
            if len(mesh.faces) == 0:  # nothing learned yet: fall back to the body
                for f in range(F):
                    out[f][p] = (verts[f, p].cpu(), faces.cpu())
                continue
            v = torch.from_numpy(np.asarray(mesh.vertices)).float().to(canon.vertices.device)
            posed_v = forward_skin_points(v, canon.vertices[p], bodies.body.skinning_weights, transforms[:, p])
            fc = torch.from_numpy(np.asarray(mesh.faces)).long()
            for f in range(F):
                out[f][p] = (posed_v[f].cpu(), fc)
    return out


def iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.logical_or(a, b).sum()
    return 1.0 if union == 0 else float(np.logical_and(a, b).sum() / union)


def prompts_for_frame(
    mesh_masks: np.ndarray, keypoints: np.ndarray, prior: np.ndarray | None, margin: int,
    plate_diff: np.ndarray | None = None,
) -> list[Prompts]:
    """Prompts of every person from rendered masks [P,H,W] and projected keypoints [P,K,2]
    (``plate_diff`` [H, W]: the frame's difference from the background plate, shared by all)."""
    P, H, W = mesh_masks.shape
    prompts = []
    for p in range(P):
        own = mesh_masks[p]
        others = mesh_masks[[q for q in range(P) if q != p]].any(0) if P > 1 else np.zeros_like(own)
        kp = np.round(keypoints[p]).astype(int)
        inside = (kp[:, 0] >= 0) & (kp[:, 0] < W) & (kp[:, 1] >= 0) & (kp[:, 1] < H)
        pos = [k for k, ok in zip(kp, inside, strict=True) if ok and own[k[1], k[0]] and not others[k[1], k[0]]]
        neg = []
        for q in range(P):
            if q == p:
                continue
            for k in np.round(keypoints[q]).astype(int):
                if 0 <= k[0] < W and 0 <= k[1] < H and not own[k[1], k[0]]:
                    neg.append(k)
        ys, xs = np.nonzero(own)
        box = (float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1)) if len(xs) else None
        prompts.append(Prompts(
            mask=own if len(xs) else None, box=box,
            positive=np.array(pos, dtype=np.float32).reshape(-1, 2) + 0.5,
            negative=np.array(neg, dtype=np.float32).reshape(-1, 2) + 0.5,
            exclude=others, prior=None if prior is None else prior[p], plate_diff=plate_diff,
        ))
    return prompts


def confidence_threshold(confidence: list[float], reliable_iou: float | None = None) -> float:
    """Frames at or above this are reliable: the median over frames (paper sec. 3.4), capped at
    ``reliable_iou`` when given, so that when every frame's masks agree with its meshes that
    well no frame is frozen."""
    median = float(np.median(confidence))
    return median if reliable_iou is None else min(median, reliable_iou)


def refresh_steps(schedule: Schedule, refreshes: int) -> list[int]:
    """The global steps at which to re-prompt: the first when the warm-up (the first stage)
    ends, so that the confidence-guided stages start from fresh confidences, the others evenly
    spaced over the rest of training. A step inside a contact stage moves to the next
    volume-rendering step (dropped when there is none).

    A pure function of the schedule, so a resumed run re-prompts at the same steps.
    """
    total = schedule.total_steps
    start = max(1, schedule.stages[0].steps) if len(schedule.stages) > 1 else 1
    out: list[int] = []
    for k in range(refreshes):
        step = start + round((total - start) * k / refreshes)
        while step < total and schedule.stages[schedule.locate(step)[0]].mode != "render":
            step += 1
        if step < total and step not in out:
            out.append(step)
    return out


def refresh_masks(scene: LayeredScene, data: SceneData, segmenter, source: str, cfg: PromptingConfig, step: int) -> Refresh:
    """Re-segment every frame from the scene's current meshes; updates ``data.masks`` in place."""
    return segment_from_bodies(scene.bodies, scene.fields, data, segmenter, source, cfg, step, scene.surface_level())


def segment_from_bodies(
    bodies: BodyParams, fields: PersonFields | None, data: SceneData, segmenter, source: str,
    cfg: PromptingConfig, step: int, level: float = 0.0,
) -> Refresh:
    """:func:`refresh_masks` from bodies (and learned ``fields`` when ``source`` is "learned").

    Without fields this needs no scene: the initial masks are made before the scene is built.
    """
    meshes = frame_meshes(bodies, fields, source, cfg.extract, level)
    with torch.no_grad():
        keypoints = bodies.posed_all().keypoints.reshape(data.frames, data.persons, -1, 3).cpu()
    return segment_from_meshes(meshes, keypoints, data, segmenter, source, cfg, step)


def segment_exported(
    bodies: BodyParams, meshes: list[tuple[np.ndarray, np.ndarray]], data: SceneData, segmenter,
    cfg: PromptingConfig, step: int,
) -> Refresh:
    """The final round (source "final"): prompts from exported meshes, per person (posed
    vertices [F, V, 3] world, faces [Fc, 3]); a person whose mesh came out empty is prompted by
    its posed body instead."""
    with torch.no_grad():
        posed = bodies.posed_all()
    F, P = data.frames, data.persons
    body_v, body_f = posed.vertices.reshape(F, P, -1, 3).cpu(), bodies.body.faces.cpu()
    per_frame = [
        [(torch.from_numpy(v[f]).float(), torch.from_numpy(fc).long()) if len(fc) else (body_v[f, p], body_f)
         for p, (v, fc) in enumerate(meshes)]
        for f in range(F)
    ]
    keypoints = posed.keypoints.reshape(F, P, -1, 3).cpu()
    return segment_from_meshes(per_frame, keypoints, data, segmenter, "final", cfg, step)


def segment_from_meshes(
    meshes: list[list[tuple[torch.Tensor, torch.Tensor]]], keypoints: torch.Tensor, data: SceneData, segmenter,
    source: str, cfg: PromptingConfig, step: int,
) -> Refresh:
    """Prompt the segmenter with per-frame, per-person posed ``meshes`` (vertices, faces) and
    the bodies' world ``keypoints`` [F, P, K, 3]; ``data.masks`` is replaced by its masks."""
    mesh_masks = []  # all frames first: the background plate needs every frame's people
    for f in range(data.frames):
        verts, faces = zip(*meshes[f], strict=True)
        inst = rasterize(list(verts), list(faces), data.cameras[f]).instance.numpy()
        mesh_masks.append(np.stack([inst == p for p in range(data.persons)]))
    images = data.images.numpy()
    plate = None
    if cfg.plate.enabled and cameras_static(data.cameras.K, data.cameras.R, data.cameras.t):
        plate = BackgroundPlate.estimate(images, np.stack([m.any(0) for m in mesh_masks]), cfg.plate)
    conf, plate_frames = [], 0
    for f in range(data.frames):
        cam = data.cameras[f]
        depth = np.stack([rasterize([v], [fc], cam).depth.numpy() for v, fc in meshes[f]])
        uv, _ = cam.project(keypoints[f])
        prior = None if data.mask_prior is None else data.mask_prior[f].numpy()
        cue = None if plate is None else plate.cue(images[f], mesh_masks[f].any(0))
        plate_frames += cue is not None
        prompts = prompts_for_frame(mesh_masks[f], uv.numpy(), prior, cfg.keypoint_margin, cue)
        masks, _ = segment_people(segmenter, images[f], prompts, depth=depth, key=f, contact_lines=cfg.contact_lines)
        data.masks[f] = torch.from_numpy(masks)
        conf.append(float(np.mean([iou(mesh_masks[f][p], masks[p]) for p in range(data.persons)])))
    threshold = confidence_threshold(conf, cfg.reliable_iou)
    reliable = int(sum(c >= threshold for c in conf))
    return Refresh(step, source, conf, threshold, reliable, plate_frames)
