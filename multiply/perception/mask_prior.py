"""Person-mask priors for people whose bodies are already known (``--init-from``, re-prompting).

The raw-video path gets its person masks from the BlazePose landmark model as a by-product of
detection. When the bodies come from elsewhere (a synthetic ground truth with noise, a body
file), the same prior is had by running only the landmark model, on the ROI each projected
body implies: centred on the hips, turned so the torso points up, sized to enclose every
projected keypoint, as BlazePose's detector would have placed it.

The landmark model's mask is "a person", not "this person": in a hug both people's crops
cover both, and both crops' landmarks can lock onto the same person, so splitting by the
landmark skeletons (as :func:`perception.assemble` does for detections) fails exactly there.
The known bodies split it instead: the union of the masks is shared between the people by a
soft nearest-projected-body rule (distance to each body's visible silhouette).
"""

from __future__ import annotations

import cv2
import numpy as np

from multiply.perception.blazepose import BlazePose
from multiply.perception.roi import roi_from_alignment

COCO_SHOULDERS = (5, 6)
COCO_HIPS = (11, 12)
HEAD_MARGIN = 1.15  # keypoints stop at the eyes and ears; the crown is a little further


def body_roi(keypoints_uv: np.ndarray, scale: float = 1.25):
    """BlazePose ROI for one person from its projected COCO-17 keypoints [17, 2] (pixels)."""
    hips = keypoints_uv[list(COCO_HIPS)].mean(0)
    shoulders = keypoints_uv[list(COCO_SHOULDERS)].mean(0)
    up = shoulders - hips
    norm = float(np.hypot(*up))
    up = up / norm if norm > 1e-6 else np.array([0.0, -1.0])
    radius = float(np.linalg.norm(keypoints_uv - hips, axis=1).max()) * HEAD_MARGIN
    return roi_from_alignment(hips, hips + radius * up, scale)


def split_by_bodies(union: np.ndarray, body_masks: np.ndarray, softness: float = 0.05) -> np.ndarray:
    """Share a foreground probability [H, W] between people by their visible body masks [P, H, W].

    Each pixel goes to the body whose silhouette is nearest, softly (temperature ``softness``
    x the image's longer side); a body's own pixels are at distance 0.
    """
    P, H, W = body_masks.shape
    if P == 1:
        return union[None].astype(np.float32)
    dist = np.stack([cv2.distanceTransform((~m).astype(np.uint8), cv2.DIST_L2, 3) if m.any() else np.full((H, W), 1e4, np.float32)
                     for m in body_masks])
    s = -dist / (softness * max(H, W))
    share = np.exp(s - s.max(0, keepdims=True))
    share /= share.sum(0, keepdims=True)
    return (union[None] * share).astype(np.float32)


def mask_prior_from_bodies(images: np.ndarray, keypoints_uv: np.ndarray, body_masks: np.ndarray, model: BlazePose) -> np.ndarray:
    """[F, P, H, W] float32 person-mask probabilities.

    ``images`` [F, H, W, 3] uint8 RGB; ``keypoints_uv`` [F, P, 17, 2] the bodies' projected
    COCO keypoints; ``body_masks`` [F, P, H, W] bool their depth-resolved silhouettes. Frames
    where the landmark model sees nobody get an empty prior (the segmenter then relies on the
    mesh prompt alone).
    """
    F, H, W = images.shape[:3]
    P = keypoints_uv.shape[1]
    out = np.zeros((F, P, H, W), np.float32)
    for f in range(F):
        masks = [pose.mask(H, W) for p in range(P) if (pose := model.landmarks(images[f], body_roi(keypoints_uv[f, p]))) is not None]
        if masks:
            out[f] = split_by_bodies(np.max(masks, axis=0), body_masks[f])
    return out
