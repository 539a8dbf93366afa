"""Loss terms as pure functions of tensors (no module state), one per paper term."""

from multiply.losses.terms import (
    eikonal,
    in_shape,
    keypoints_2d,
    mask_l1,
    observed_joint_weights,
    opacity_bce,
    pose_prior,
    rgb_l1,
    shape_prior,
    temporal_smoothness,
    translation_prior,
)

__all__ = [
    "eikonal",
    "in_shape",
    "keypoints_2d",
    "mask_l1",
    "observed_joint_weights",
    "opacity_bce",
    "pose_prior",
    "rgb_l1",
    "shape_prior",
    "temporal_smoothness",
    "translation_prior",
]
