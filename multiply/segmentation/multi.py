"""Several people per frame: prompts built from the rendered meshes, overlaps resolved by depth.

:func:`prompts_from_meshes` builds MultiPly's progressive prompts (paper sec. 3.3) for every
person from their rendered instance masks and projected keypoints: the mask's box grown by 3%,
the mask itself, positive points = own keypoints inside the own mask and outside every other
mask, negative points = other people's keypoints outside the own mask plus a few random
background pixels (outside every mask), and ``exclude`` = the other people's mask pixels.

:func:`segment_people` runs a segmenter once per person (one ``key`` for the frame, so a SAM
embedding is computed once) and makes the masks disjoint with :func:`resolve_overlaps`: a pixel
claimed by several people goes to the claimant whose rendered mesh is nearest there
(``depth[p]`` is person p's mesh depth, ``inf`` where the mesh is absent); where no claimant's
mesh covers the pixel it goes to the claimant with the highest score (ties: lower index).
Optionally it then moves the lines between touching people onto colour evidence
(:mod:`multiply.segmentation.contact_lines`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from multiply.segmentation.base import Prompts, Segmenter, mask_box
from multiply.segmentation.contact_lines import ContactLineConfig, refine_contact_lines

__all__ = ["segment_people", "resolve_overlaps", "prompts_from_meshes"]


def resolve_overlaps(
    masks: np.ndarray, scores: np.ndarray, depth: np.ndarray | None = None
) -> np.ndarray:
    """``[P, H, W]`` bool masks made disjoint (a new array); see the module docstring."""
    masks = np.array(masks, dtype=bool, copy=True)
    scores = np.asarray(scores, dtype=np.float64)
    contested = masks.sum(axis=0) > 1
    if not contested.any():
        return masks
    claim = masks[:, contested]  # [P, C]
    by_score = np.argmax(np.where(claim, scores[:, None], -np.inf), axis=0)
    winner = by_score
    if depth is not None:
        d = np.asarray(depth, dtype=np.float64)
        if d.shape != masks.shape:
            raise ValueError(f"depth has shape {d.shape}, masks {masks.shape}")
        d = d[:, contested]
        d = np.where(claim & np.isfinite(d), d, np.inf)
        has_depth = np.isfinite(d.min(axis=0))
        winner = np.where(has_depth, np.argmin(d, axis=0), by_score)
    resolved = np.zeros_like(claim)
    resolved[winner, np.arange(claim.shape[1])] = True
    masks[:, contested] = resolved
    return masks


def segment_people(
    segmenter: Segmenter,
    image: np.ndarray,
    prompts: Sequence[Prompts],
    depth: np.ndarray | None = None,
    key: object | None = None,
    contact_lines: ContactLineConfig | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """``(masks [P,H,W] bool, disjoint; scores [P] float)`` for the people of one frame; with
    ``contact_lines``, the lines where people meet are then moved by colour (:func:`refine_contact_lines`)."""
    h, w = np.asarray(image).shape[:2]
    if len(prompts) == 0:
        return np.zeros((0, h, w), dtype=bool), np.zeros(0, dtype=np.float64)
    results = [segmenter.segment(image, p, key=key) for p in prompts]
    masks = np.stack([r.mask.astype(bool) for r in results])
    scores = np.array([r.score for r in results], dtype=np.float64)
    masks = resolve_overlaps(masks, scores, depth)
    if contact_lines is not None:
        masks = refine_contact_lines(image, masks, contact_lines)
    return masks, scores


def _inside(mask: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Which ``(x, y)`` points (finite, inside the image) fall on ``mask``."""
    h, w = mask.shape
    res = np.zeros(len(points), dtype=bool)
    if len(points) == 0:
        return res
    finite = np.isfinite(points).all(axis=1)
    j = np.floor(np.where(finite, points[:, 0], -1)).astype(int)
    i = np.floor(np.where(finite, points[:, 1], -1)).astype(int)
    ok = finite & (i >= 0) & (i < h) & (j >= 0) & (j < w)
    res[ok] = mask[i[ok], j[ok]]
    return res


def _grown_box(mask: np.ndarray, margin: float) -> tuple[float, float, float, float] | None:
    box = mask_box(mask)
    if box is None:
        return None
    h, w = mask.shape
    gx, gy = margin * (box[2] - box[0]), margin * (box[3] - box[1])
    return (
        max(0.0, box[0] - gx),
        max(0.0, box[1] - gy),
        min(float(w), box[2] + gx),
        min(float(h), box[3] + gy),
    )


def prompts_from_meshes(
    masks: np.ndarray,
    keypoints: Sequence[np.ndarray],
    prior: np.ndarray | None = None,
    box_margin: float = 0.03,
    n_background: int = 10,
    seed: int = 0,
) -> list[Prompts]:
    """MultiPly prompts for P people from rendered instance masks ``[P, H, W]`` (occlusion
    resolved, so disjoint) and projected keypoints (``P`` arrays ``[J, 2]`` of ``(x, y)``;
    NaN rows are ignored). ``prior`` (``[H, W]`` shared, or ``[P, H, W]``) is passed on; a
    shared prior is cut to each person's grown box so it does not pull in everybody else."""
    masks = np.asarray(masks, dtype=bool)
    n_people = masks.shape[0]
    kps = [np.asarray(k, dtype=np.float64).reshape(-1, 2) for k in keypoints]
    if len(kps) != n_people:
        raise ValueError(f"{len(kps)} keypoint sets for {n_people} masks")
    count = masks.sum(axis=0)
    rng = np.random.default_rng(seed)
    free = np.flatnonzero(count == 0)
    out = []
    for p in range(n_people):
        others = (count - masks[p]) > 0  # any other person's mask
        own = kps[p][_inside(masks[p], kps[p]) & ~_inside(others, kps[p])]
        theirs = [
            kps[q][~_inside(masks[p], kps[q]) & np.isfinite(kps[q]).all(1)]
            for q in range(n_people)
            if q != p
        ]
        negative = np.concatenate(theirs) if theirs else np.zeros((0, 2))
        if n_background > 0 and len(free):
            pick = rng.choice(free, size=min(n_background, len(free)), replace=False)
            ys, xs = np.unravel_index(pick, count.shape)
            negative = np.concatenate([negative, np.stack([xs + 0.5, ys + 0.5], axis=1)])
        box = _grown_box(masks[p], box_margin)
        exclude = others & ~masks[p]
        out.append(Prompts(masks[p], box, own, negative, exclude, _person_prior(prior, p, box)))
    return out


def _person_prior(prior: np.ndarray | None, p: int, box) -> np.ndarray | None:
    if prior is None:
        return None
    prior = np.asarray(prior, dtype=np.float32)
    if prior.ndim == 3:
        return prior[p]
    if box is None:
        return None
    cut = np.zeros_like(prior)
    x0, y0, x1, y1 = int(box[0]), int(box[1]), int(np.ceil(box[2])), int(np.ceil(box[3]))
    cut[y0:y1, x0:x1] = prior[y0:y1, x0:x1]
    return cut
