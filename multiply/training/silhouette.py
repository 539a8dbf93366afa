"""Body fit to instance masks: poses, translations and shapes that explain the silhouettes.

Runs before the neural fields are trained. The volume renderer refines poses too, but it sees
one frame per step and a few dozen pose updates per frame over a whole preview run; the
initial poses (from keypoint fitting, or a perturbed ground truth) are off by about 0.1 rad per
joint and several centimetres, which no field can hide. This stage moves every frame's bodies
at once, in a few seconds, with two 2D chamfer terms between the projected body and its mask:

* **inside**: every projected body vertex should fall on its person's mask or on another
  person's mask (where it may be hidden behind them). The penalty is the distance transform of
  the allowed region, sampled bilinearly at the projected vertex, so it is differentiable.
* **cover**: every pixel of a person's mask should have a projected vertex of that person
  nearby. Geman-McClure-robust, because masks include clothing and hair the naked body does
  not reach; what is far away (a skirt, a coat) stops pulling.

plus, when 2D keypoint detections are given, their Geman-McClure reprojection error (it fixes
limbs in front of the body, which the silhouette cannot see), temporal smoothness (second
differences of pose and translation over frames), a pose prior towards the initial estimate
and a shape prior. Optionally (``w_interpenetration``, off by default), with several people,
**interpenetration**: the vertices of one body that lie inside another (signed distance to the
other body's nearest vertex along its normal, :func:`multiply.losses.interperson.penetration_depth`)
are pushed out. Distances are in units of the image's longer side, so the weights do not
depend on resolution. All frames and people are one batch.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from scipy.spatial import cKDTree
from torch import Tensor

from multiply.body.base import COCO17, BodyModel
from multiply.body.lbs import (
    add_translation,
    forward_kinematics,
    keypoint_moments,
    keypoints_from_transforms,
    regressor_moments,
    skin,
    tree_levels,
)
from multiply.losses.interperson import penetration_depth
from multiply.losses.terms import (
    keypoints_2d,
    observed_joint_weights,
    pose_prior,
    shape_prior,
    temporal_smoothness,
    translation_prior,
)
from multiply.rendering.camera import Camera
from multiply.rendering.raster import vertex_normals
from multiply.training.bodies import BodyInit

# The COCO-17 keypoints each driven joint's rotation places (its children); none for the
# ankles and wrists (COCO has no toes or fingers). Keys are the 21 driven Anny / SMPL joints.
_FACE = ("nose", "left_eye", "right_eye", "left_ear", "right_ear")
_SHOULDERS = ("left_shoulder", "right_shoulder")
_JOINT_KEYPOINTS = {
    "pelvis": _SHOULDERS + ("left_hip", "right_hip"), "spine1": _SHOULDERS, "spine2": _SHOULDERS,
    "spine3": _SHOULDERS, "chest": _SHOULDERS, "neck": _FACE, "head": _FACE,
    "left_collar": ("left_shoulder",), "right_collar": ("right_shoulder",),
    "left_shoulder": ("left_elbow",), "right_shoulder": ("right_elbow",),
    "left_elbow": ("left_wrist",), "right_elbow": ("right_wrist",),
    "left_hip": ("left_knee",), "right_hip": ("right_knee",),
    "left_knee": ("left_ankle",), "right_knee": ("right_ankle",),
}


def joint_keypoints(joint_names: list[str]) -> list[list[int]]:
    """For each joint name, the COCO-17 indices of the keypoints its rotation places (empty if
    none or unknown)."""
    return [[COCO17.index(k) for k in _JOINT_KEYPOINTS.get(n, ())] for n in joint_names]


@dataclass
class SilhouetteFitConfig:
    """Schedule and weights of the mask fit (``iterations = 0`` disables it)."""

    iterations: int = 200
    lr_pose: float = 0.01  # Adam, radians
    lr_translation: float = 0.004  # metres
    lr_shape: float = 0.005  # phenotype units
    vertices: int = 1500  # body vertices drawn per person (fixed subset)
    pixels: int = 600  # mask pixels drawn per person and frame (redrawn each step)
    rho: float = 0.02  # Geman-McClure scale of the cover term, fraction of the long side
    w_inside: float = 1.0
    w_cover: float = 1.0
    w_temporal: float = 300.0  # on squared second differences (radians, metres); swept 30-1000 on the hug
    # Factor on w_temporal for a joint whose child keypoints are detected in all three frames of
    # the acceleration (losses.terms.observed_joint_weights); 1: every joint alike. Measured
    # (docs/design.md, Body fit): 1-person walk V-IoU 0.673 -> 0.712, 3-person hug MPJPE 39.9 ->
    # 36.3 mm, 2-person hug V-IoU 0.728 -> 0.721.
    temporal_observed: float = 0.3
    w_pose_prior: float = 1e-3  # squared deviation from the initial pose
    w_shape_prior: float = 1e-2
    w_translation_prior: float = 0.0  # squared deviation (m) from the initial translation: depth is weakly observed
    w_keypoints: float = 1.0  # 2D keypoint reprojection, when detections are given
    rho_keypoints: float = 0.05  # Geman-McClure scale of the keypoint term, fraction of the long side
    min_pixels: int = 20  # a person with a smaller mask in a frame is not fitted there
    # Squared penetration depth / penetration_scale^2, per ordered pair of people. Off: on the
    # raw-video hugs it removed the overlap of the keypoint fit (2p 3.5 -> 0.02 l) but the poses
    # got worse (3p MPJPE 140 -> 160-176 mm at weights 0.1-1): where BlazePose misreads people in
    # contact, pushing them apart moves the wrong parts (docs/design.md, Body fit).
    w_interpenetration: float = 0.0
    penetration_scale: float = 0.02  # metres
    penetration_points: int = 500  # vertices of each body tested against the others (of the fixed subset)
    nearest_every: int = 5  # iterations between nearest-vertex searches of the penetration term
    seed: int = 0


@dataclass
class SilhouetteFitResult:
    """The fitted bodies and how the loss went."""

    init: BodyInit
    losses: list[float]  # total loss per iteration
    inside_px: float  # final mean distance of projected vertices outside the allowed region
    cover_px: float  # final mean distance of mask pixels to the nearest projected vertex


def _distance_outside(allowed: np.ndarray) -> np.ndarray:
    """Per-pixel distance (pixels) to the nearest allowed pixel; 0 inside."""
    if not allowed.any():
        return np.zeros(allowed.shape, np.float32)
    return cv2.distanceTransform((~allowed).astype(np.uint8), cv2.DIST_L2, 5).astype(np.float32)


def _nearest_projected(pixels: Tensor, points: Tensor) -> Tensor:
    """Index [B, S] of the nearest of ``points`` [B, n, 2] to each of ``pixels`` [B, S, 2].

    On the CPU one 2D KD-tree per batch row (scipy): about 3x faster than ``cdist`` + ``argmin``
    over the full [B, S, n] distance table at the fit's sizes (64 x 600 x 1500), and exact in
    float64 where the table's matrix-product distances are not. On a GPU the table is cheap.
    """
    if pixels.device.type != "cpu":
        with torch.no_grad():
            return torch.cdist(pixels, points).argmin(-1)
    px, pt = pixels.detach().double().numpy(), points.detach().double().numpy()
    # Unbalanced, uncompacted trees: a quarter faster to build at this size, the same answers.
    idx = np.stack([cKDTree(pt[b], balanced_tree=False, compact_nodes=False).query(px[b], k=1)[1] for b in range(len(px))])
    return torch.from_numpy(idx).long()


def fit_to_masks(
    body: BodyModel, init: BodyInit, masks: Tensor, cameras: Camera, config: SilhouetteFitConfig | None = None,
    on_step: Callable[[int, int], None] | None = None, keypoints: Tensor | None = None,
) -> SilhouetteFitResult:
    """Fit ``init`` ([F, P, ...]) to ``masks`` [F, P, H, W] bool seen by ``cameras`` (batched over F).

    ``keypoints`` [F, P, 17, 3] (x, y in pixels, confidence) adds a robust reprojection term on
    the body's COCO-17 keypoints (needs a body model with a ``keypoint_regressor`` [17, V]).

    ``on_step(step, total)`` is called after every iteration (progress; it may raise to cancel).
    """
    cfg = config or SilhouetteFitConfig()
    Fn, P, H, W = masks.shape
    side = float(max(H, W))
    if cfg.iterations <= 0:
        return SilhouetteFitResult(init, [], float("nan"), float("nan"))
    gen = torch.Generator().manual_seed(cfg.seed)
    masks_np = masks.cpu().numpy().astype(bool)
    union = masks_np.any(1)
    dist = np.stack([_distance_outside(union[f]) for f in range(Fn)])  # [F, H, W]
    dev = body.skinning_weights.device
    dist_t = torch.from_numpy(dist / side)[:, None].to(dev)  # [F, 1, H, W]
    counts = masks.flatten(2).sum(-1).to(dev)  # [F, P]
    active = (counts >= cfg.min_pixels).float()  # [F, P]

    V = body.skinning_weights.shape[0]
    vidx = torch.randperm(V, generator=gen)[: min(cfg.vertices, V)].to(dev)
    n_sil = len(vidx)
    use_kp = keypoints is not None and cfg.w_keypoints > 0 and hasattr(body, "keypoint_regressor")
    if use_kp:  # keypoints through per-shape moments, not by skinning the regressor's 8k vertices
        kp_support, kp_rw = regressor_moments(body.keypoint_regressor.float(), body.skinning_weights.float())
        kp_rw_sum = kp_rw.sum(1)
        kp_target = keypoints.float().to(dev)
    joint_w = None
    if keypoints is not None and cfg.temporal_observed != 1.0 and hasattr(body, "joint_names"):
        joint_w = observed_joint_weights(keypoints[..., 2].float().to(dev), joint_keypoints(list(body.joint_names)), cfg.temporal_observed)
    weights_sub = body.skinning_weights[vidx].float()
    parents = body.parents.tolist()
    levels = tree_levels(parents)

    shape = init.shape.float().to(dev).clone().requires_grad_(True)
    pose = init.pose.float().to(dev).clone().requires_grad_(True)
    transl = init.translation.float().to(dev).clone().requires_grad_(True)
    pose0, shape0, transl0 = pose.detach().clone(), shape.detach().clone(), transl.detach().clone()
    opt = torch.optim.Adam([
        {"params": [pose], "lr": cfg.lr_pose},
        {"params": [transl], "lr": cfg.lr_translation},
        {"params": [shape], "lr": cfg.lr_shape},
    ])
    sample_weights = masks.cpu().reshape(Fn * P, H * W).float() + 1e-12  # drawn on the CPU (seeded)
    cams = cameras.to(dev)
    history: list[float] = []
    use_pen = P > 1 and cfg.w_interpenetration > 0
    faces = body.faces.to(dev)
    pen_nearest: dict[tuple[int, int], Tensor] = {}
    for it in range(cfg.iterations):
        # LBS of the vertex subset only; the rest shape is computed once per person.
        rest_v, rest_j = body.rest(shape)  # [P, V, 3], [P, J, 3]
        J = rest_j.shape[1]
        _, A = forward_kinematics(rest_j[None].expand(Fn, -1, -1, -1).reshape(Fn * P, J, 3), pose.reshape(Fn * P, J, 3), parents, levels)
        A = add_translation(A, transl.reshape(Fn * P, 3))
        sub = rest_v[:, vidx][None].expand(Fn, -1, -1, -1).reshape(Fn * P, len(vidx), 3)
        skinned = skin(sub, weights_sub, A)  # [F*P, n, 3]
        verts = skinned.reshape(Fn, P * n_sil, 3)
        uv, _ = cams.project(verts)  # [F, P*Vs, 2] pixels
        grid = torch.stack([uv[..., 0] / W * 2 - 1, uv[..., 1] / H * 2 - 1], -1)[:, None]
        d_in = F.grid_sample(dist_t, grid, mode="bilinear", padding_mode="border", align_corners=False)
        d_in = d_in.reshape(Fn, P, n_sil)
        inside = (d_in.pow(2).mean(-1) * active).sum() / active.sum().clamp_min(1)

        # Mask pixels drawn uniformly from each person's mask (with replacement). Without the
        # cover term (segmented masks: keypoints only) it is measured once, for the report.
        if cfg.w_cover > 0 or it == cfg.iterations - 1:
            pix = torch.multinomial(sample_weights, cfg.pixels, replacement=True, generator=gen).to(dev)  # [F*P, S]
            pxy = torch.stack([pix % W, pix // W], -1).float() + 0.5
            own = uv.reshape(Fn * P, n_sil, 2) / side
            nearest = _nearest_projected(pxy / side, own)  # [F*P, S]; only the chosen pair carries gradient
            picked = torch.gather(own, 1, nearest[..., None].expand(-1, -1, 2))
            d2 = (pxy / side - picked).pow(2).sum(-1)  # [F*P, S]
            r2 = cfg.rho**2
            cover_gm = (d2 / (d2 + r2)).mean(-1).reshape(Fn, P)
            cover = (cover_gm * active).sum() / active.sum().clamp_min(1)
        else:
            cover = uv.new_zeros(())

        loss = (
            cfg.w_inside * inside / (cfg.rho**2)
            + cfg.w_cover * cover
            + cfg.w_temporal * temporal_smoothness(pose, transl, joint_w)
            + cfg.w_pose_prior * pose_prior(pose, pose0)
            + cfg.w_shape_prior * shape_prior(shape, shape0)
            + cfg.w_translation_prior * translation_prior(transl, transl0)
        )
        if use_pen:
            normals = torch.stack([vertex_normals(rest_v[p], faces)[vidx] for p in range(P)])
            A_rot = A.clone()
            A_rot[..., :3, 3] = 0.0
            sub_n = normals[None].expand(Fn, -1, -1, -1).reshape(Fn * P, n_sil, 3)
            posed_n = F.normalize(skin(sub_n, weights_sub, A_rot), dim=-1).reshape(Fn, P, n_sil, 3)
            posed_v = skinned.reshape(Fn, P, n_sil, 3)
            n_test = min(cfg.penetration_points, n_sil)
            pen = posed_v.new_zeros(())
            for p in range(P):
                for q in range(P):
                    if p != q:
                        fresh = it % max(cfg.nearest_every, 1) == 0 or (p, q) not in pen_nearest
                        depth, pen_nearest[p, q] = penetration_depth(
                            posed_v[:, p, :n_test], posed_v[:, q], posed_n[:, q], None if fresh else pen_nearest[p, q]
                        )
                        pen = pen + (depth / cfg.penetration_scale).pow(2).mean()
            loss = loss + cfg.w_interpenetration * pen
        if use_kp:
            moments = keypoint_moments(kp_rw, rest_v[:, kp_support])  # [P, 17, J, 3]
            kp3 = keypoints_from_transforms(moments, kp_rw_sum, A.reshape(Fn, P, J, 4, 4))  # [F, P, 17, 3]
            kuv = cams.project(kp3.reshape(Fn, -1, 3))[0].reshape(Fn, P, -1, 2)
            loss = loss + cfg.w_keypoints * keypoints_2d(kuv, kp_target, cfg.rho_keypoints * side)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        with torch.no_grad():
            shape.clamp_(0.0, 1.0)
        history.append(float(loss.detach()))
        if on_step is not None:
            on_step(len(history), cfg.iterations)
    # The last iteration's mean distances, in pixels (report.json's body_fit summary).
    inside_px = float((d_in.detach().mean(-1) * active).sum() / active.sum().clamp_min(1)) * side
    cover_px = float((d2.detach().sqrt().mean(-1).reshape(Fn, P) * active).sum() / active.sum().clamp_min(1)) * side
    fitted = BodyInit(shape.detach().cpu().clone(), pose.detach().cpu().clone(), transl.detach().cpu().clone())
    return SilhouetteFitResult(fitted, history, inside_px, cover_px)
