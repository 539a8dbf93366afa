"""The per-step loss terms of the layered reconstruction (paper section 3.5).

Weights and schedules live with the trainer (:mod:`multiply.training.objective`); these
functions only compute the raw terms.
"""

from __future__ import annotations

import torch
from torch import Tensor


def rgb_l1(pred: Tensor, target: Tensor) -> Tensor:
    """Mean absolute colour error over rays [R, 3]."""
    return (pred - target).abs().mean()


def mask_l1(opacity: Tensor, masks: Tensor, weight: Tensor | None = None) -> Tensor:
    """L1 between per-person rendered opacity [R, P] and instance masks [R, P] (0/1).

    ``weight`` [R] down-weights rays whose mask is unreliable (e.g. low-confidence frames).
    """
    err = (opacity - masks.to(opacity.dtype)).abs().sum(-1)
    if weight is not None:
        err = err * weight
    return err.mean()


def eikonal(gradients: Tensor) -> Tensor:
    """(|grad sdf| - 1)^2 averaged over points [..., 3]."""
    return (gradients.norm(dim=-1) - 1.0).pow(2).mean()


def opacity_bce(opacity: Tensor, eps: float = 1e-3) -> Tensor:
    """Binary cross-entropy of each ray's total opacity with itself: pushes it to 0 or 1."""
    o = opacity.sum(-1).clamp(eps, 1.0 - eps)
    return -(o * torch.log(o) + (1.0 - o) * torch.log(1.0 - o)).mean()


def in_shape(sdf_inside: Tensor) -> Tensor:
    """Points known to be inside the body [..] must have negative SDF (hinge on sdf > 0)."""
    return torch.relu(sdf_inside).mean()


def temporal_smoothness(pose: Tensor, translation: Tensor, joint_weights: Tensor | None = None) -> Tensor:
    """Squared second differences over frames of pose [F, P, J, 3] and translation [F, P, 3].

    ``joint_weights`` [F - 2, P, J] scales each joint's acceleration at each middle frame (1:
    the plain term), e.g. :func:`observed_joint_weights`."""
    if pose.shape[0] < 3:
        return pose.sum() * 0.0
    acc_pose = (pose[2:] - 2 * pose[1:-1] + pose[:-2]).pow(2).sum(-1)
    if joint_weights is not None:
        acc_pose = acc_pose * joint_weights
    acc_tr = translation[2:] - 2 * translation[1:-1] + translation[:-2]
    return acc_pose.mean() + acc_tr.pow(2).sum(-1).mean()


def observed_joint_weights(
    confidence: Tensor, joint_keypoints: list[list[int]], observed: float, threshold: float = 0.5
) -> Tensor:
    """Per-joint weights [F - 2, P, J] of the temporal term from keypoint confidences [F, P, K]:
    ``observed`` for a joint whose rotation places keypoints (``joint_keypoints[j]``, COCO
    indices; empty: none) that are all detected (confidence > threshold) in the three frames
    of the acceleration, 1 otherwise.

    Why: the smoothness prior is what decides a joint the images do not show, so it must be
    strong there; where every frame sees where the joint puts its child, the images decide and
    a strong prior only flattens real fast motion (a waving arm at 10 fps)."""
    seen = confidence > threshold  # [F, P, K]
    F_, P = seen.shape[:2]
    out = torch.ones(max(F_ - 2, 0), P, len(joint_keypoints), dtype=torch.float32, device=confidence.device)
    for j, kps in enumerate(joint_keypoints):
        if kps:
            ok = seen[..., kps].all(-1)  # [F, P]
            out[:, :, j][ok[2:] & ok[1:-1] & ok[:-2]] = observed
    return out


def pose_prior(pose: Tensor, init_pose: Tensor) -> Tensor:
    """Squared deviation of the pose from its initialisation (the estimate we start from)."""
    return (pose - init_pose).pow(2).sum(-1).mean()


def translation_prior(translation: Tensor, init_translation: Tensor) -> Tensor:
    """Mean squared distance (m^2) of the translations [F, P, 3] from their initialisation."""
    return (translation - init_translation).pow(2).sum(-1).mean()


def shape_prior(shape: Tensor, init_shape: Tensor) -> Tensor:
    """Squared deviation of the shape parameters from their initialisation."""
    return (shape - init_shape).pow(2).sum(-1).mean()


def keypoints_2d(pred: Tensor, target: Tensor, rho: float) -> Tensor:
    """Geman-McClure reprojection error of keypoints, weighted by detection confidence.

    pred [P, K, 2] projected body keypoints (pixels), target [P, K, 3] = (x, y, confidence);
    ``rho`` in pixels sets where the penalty saturates, so wrong detections cannot drag a body.
    """
    err2 = (pred - target[..., :2]).pow(2).sum(-1)
    gm = err2 / (err2 + rho * rho)
    conf = target[..., 2]
    return (gm * conf).sum() / conf.sum().clamp_min(1.0)
