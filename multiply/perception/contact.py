"""People in contact, read one at a time with the others painted out.

BlazePose's landmark model is a single-person model. Shown two people in an embrace, it
reads one skeleton across both, the head of one with the legs of the other, and the detector
returns one box for the pair. Inpainting the first reading away (``BlazePose.find``) does not
help then, because that first reading is already a mix of the two. Measured on the synthetic
2-person hug (512 px, frames 12-31): the plain reading of each person's ROI is 5-21 px off the
person it was meant for. With the *other* person's pixels greyed out (their ground-truth
mask), the same model, on the same ROI, reads each of them to 2.5-4.7 px (presence 0.91-0.97).

Here the other people's pixels come from the previous frame. People move a few pixels between
frames, so each person's last person mask, grown a little and minus the reader's own last
mask (overlaps go to the nearer skeleton), stands in for where the others are now. The painted
region is inpainted from its surroundings: a grey person-shaped blob is itself segmented as
part of a person, and the masks then grow into each other frame by frame. Each isolated
reading's mask, cut to the unpainted pixels, is the person's mask for the next frame, so the
chain sustains itself through a long embrace, started from the frames before the people
touch; a member whose reading fails is held (painted out with its last mask) for a few frames.

:func:`read_in_contact` runs after ``BlazePose.find`` on a frame, with the previous frame's
poses: for each group of people whose grown boxes overlapped in the previous frame (after
dropping double readings of one person), the isolated readings replace what the plain search
found in that group's region, unless the isolated readings found fewer people than the plain
search did there. Measured with ``benchmarks/bench_perception_synth.py`` (docs/perception.md):
the share of half-visible people found on the 2- and 3-person hugs went from 0.65-0.77 to
0.97-1.00, with no id switches; the real clips keep their track counts.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from multiply.perception.blazepose import BlazePose, Pose, keypoint_similarity
from multiply.perception.roi import Roi
from multiply.perception.skeleton import split_masks


@dataclass
class ContactConfig:
    """When and how people in contact are read one at a time."""

    enabled: bool = True
    box_margin: float = 0.1  # boxes grown by this fraction of their size before testing overlap
    dilate: float = 0.01  # the others' masks grown by this fraction of the frame's long side
    mask_threshold: float = 0.5  # person-mask probability counted as the person
    fill: str = "inpaint"  # how the others are painted over: "inpaint" or "grey"
    min_score: float = 0.5  # isolated readings below this pose score are dropped
    # Two readings whose person masks share more than this fraction of the smaller mask are one
    # person read twice (e.g. upper and lower body from two ROIs), not two people in contact.
    # Measured: such doubles on the basketball clip 0.56-0.94; the hug's two people 0.01-0.15.
    same_person: float = 0.4
    # Keypoint similarity above which two isolated readings are one person. People in contact
    # overlap in the image, so their skeletons can agree closely: at the plain search's 0.5
    # the orbiting hug lost a person in 9 of 32 frames.
    same_reading: float = 0.9
    # A reading this similar (keypoint similarity) to a member's last pose is still that member
    # (used to accept a retried reading). Consecutive frames of one person at 10 fps score
    # about 0.9; a skeleton read across two people less.
    still_same: float = 0.7
    # A group is read again unless the plain search found each member as themselves: a plain
    # pose at least this similar to the member's last pose. At 0.7 (``still_same``) the plain
    # readings of the orbiting 2-person hug drifted into two chimeras over frames 7-10 while
    # each stayed 0.74-0.96 like its own last reading, and the pair then merged into one
    # (one person found in 38 % of the frames); at 0.85 each is read in isolation from the
    # first frame a reading slips. Sweep in docs/perception.md (*People in contact*).
    trust_plain: float = 0.85
    hold: int = 3  # frames a member whose isolated reading failed is still painted over for the others
    # A member the landmark model does not see on its last ROI is read again on that ROI scaled
    # by these factors; the best-scored reading that is still like the member's last pose
    # (``still_same``) is kept. Measured on the 3-person static hug: the person in the middle
    # was lost for 2 frames (pose presence < 0.5 on its ROI), read on 0.85 or 1.3 times the ROI
    # at scores 0.67-0.85, keypoint similarity 0.77-0.87.
    retry_scales: tuple[float, ...] = (0.85, 1.3)


def _grown(box: np.ndarray, margin: float) -> np.ndarray:
    size = box[2:] - box[:2]
    return np.concatenate([box[:2] - margin * size, box[2:] + margin * size])


def _overlap(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(np.all(np.maximum(a[:2], b[:2]) < np.minimum(a[2:], b[2:])))


def contact_groups(boxes: list[np.ndarray], margin: float) -> list[list[int]]:
    """Indices of boxes ([4] x0, y0, x1, y1) grouped by overlap of their grown boxes,
    transitively; only groups of two or more."""
    grown = [_grown(np.asarray(b, float), margin) for b in boxes]
    parent = list(range(len(boxes)))

    def root(i: int) -> int:
        while parent[i] != i:
            i = parent[i]
        return i

    for i in range(len(boxes)):
        for j in range(i + 1, len(boxes)):
            if _overlap(grown[i], grown[j]):
                parent[root(j)] = root(i)
    groups: dict[int, list[int]] = {}
    for i in range(len(boxes)):
        groups.setdefault(root(i), []).append(i)
    return [g for g in groups.values() if len(g) > 1]


def isolated_image(image: np.ndarray, own: np.ndarray, others: np.ndarray, dilate_px: int, fill: str) -> tuple[np.ndarray, np.ndarray]:
    """``image`` with the pixels of ``others`` (bool [H, W]), grown by ``dilate_px``, painted
    over except where ``own`` (bool [H, W]) is; and the painted region (bool [H, W]).

    ``fill`` "inpaint" fills from the surroundings (the background, mostly), "grey" paints mid
    grey; a grey person-shaped blob is itself read as part of a person by the segmentation."""
    if dilate_px > 0:
        k = 2 * dilate_px + 1
        others = cv2.dilate(others.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))) > 0
    painted = others & ~own
    if fill == "inpaint":
        return cv2.inpaint(image, painted.astype(np.uint8), 3, cv2.INPAINT_TELEA), painted
    out = image.copy()
    out[painted] = 128
    return out, painted


def distinct_people(poses: list[Pose], height: int, width: int, config: ContactConfig) -> list[Pose]:
    """``poses`` best score first, without those whose person mask lies mostly (more than
    ``config.same_person`` of the smaller mask) on a better-scored one's: second readings."""
    kept: list[tuple[Pose, np.ndarray]] = []
    for pose in sorted(poses, key=lambda p: -p.score):
        m = pose.mask(height, width) >= config.mask_threshold
        if not any((m & k).sum() > config.same_person * max(min(m.sum(), k.sum()), 1) for _, k in kept):
            kept.append((pose, m))
    return [p for p, _ in kept]


def _each_found(group: list[int], previous: list[Pose], found: list[Pose], threshold: float) -> bool:
    """Whether every member's last pose has its own plain reading with keypoint similarity
    of at least ``threshold`` (greedy, most similar pairs first)."""
    pairs = sorted(((keypoint_similarity(previous[i], p), i, k) for i in group for k, p in enumerate(found)), reverse=True)
    members, used = set(), set()
    for sim, i, k in pairs:
        if sim >= threshold and i not in members and k not in used:
            members.add(i)
            used.add(k)
    return len(members) == len(group)


def _centre(pose: Pose) -> np.ndarray:
    return pose.landmarks[[23, 24], :2].mean(0)  # hip centre


def _retry(image: np.ndarray, model: BlazePose, roi: Roi, last: Pose, cfg: ContactConfig) -> Pose | None:
    """The best-scored reading on ``roi`` scaled by ``cfg.retry_scales`` that is still like
    ``last`` (keypoint similarity >= ``cfg.still_same``), or None."""
    best = None
    for scale in cfg.retry_scales:
        pose = model.landmarks(image, replace(roi, size=roi.size * scale))
        if pose is None or pose.score < cfg.min_score or keypoint_similarity(last, pose) < cfg.still_same:
            continue
        if best is None or pose.score > best.score:
            best = pose
    return best


def _read_group(image: np.ndarray, model: BlazePose, group: list[int], previous: list[Pose],
                masks: list[np.ndarray], own: list[np.ndarray], cfg: ContactConfig) -> dict[int, Pose]:
    """Each member of ``group`` (indices into ``previous``) read on its last ROI with the other
    members painted out; member index -> accepted reading."""
    H, W = image.shape[:2]
    dilate_px = int(round(cfg.dilate * max(H, W)))
    read: dict[int, Pose] = {}
    for i in group:
        others = np.zeros((H, W), bool)
        for j in group:
            if j != i:
                others |= masks[j]
        iso, painted = isolated_image(image, own[i], others, dilate_px, cfg.fill)
        roi = previous[i].next_roi(model.config.roi_scale)
        pose = model.landmarks(iso, roi)
        if pose is None or pose.score < cfg.min_score:
            pose = _retry(iso, model, roi, previous[i], cfg)
        if pose is not None and pose.score >= cfg.min_score:
            pose.set_mask(pose.mask(H, W) * ~painted)  # the painted pixels are the others'
            read[i] = pose
    # People in contact overlap in the image, so their skeletons may agree closely; only
    # near-identical readings are one person, kept for the member it resembles more.
    like = {i: keypoint_similarity(previous[i], pose) for i, pose in read.items()}
    for i in sorted(read, key=lambda k: like[k]):  # least alike first
        if any(keypoint_similarity(read[j], read[i]) >= cfg.same_reading for j in read if j != i and like[j] >= like[i]):
            del read[i]
    return read


def read_in_contact(image: np.ndarray, model: BlazePose, previous: list[Pose], found: list[Pose],
                    config: ContactConfig | None = None) -> tuple[list[Pose], list[Pose]]:
    """``found`` (this frame's plain search) with people in contact read again in isolation.

    ``previous`` are the previous frame's poses (their masks and ROIs are used). Returns the
    poses of this frame: the plain ones outside every contact group, and per group either the
    isolated readings or, where those found fewer people, the plain ones; and the previous
    poses of group members whose isolated reading failed (to be held for the next frame, so
    that one bad frame does not end the chain).
    """
    cfg = config or ContactConfig()
    if not cfg.enabled or len(previous) < 2:
        return found, []
    H, W = image.shape[:2]
    previous = distinct_people(previous, H, W, cfg)
    groups = contact_groups([p.box() for p in previous], cfg.box_margin)
    if not groups:
        return found, []
    keep, held = list(found), []
    masks = own = None  # the previous people's masks, made once a group needs reading again
    for group in groups:
        region = _grown(np.concatenate([np.min([previous[i].box()[:2] for i in group], 0),
                                        np.max([previous[i].box()[2:] for i in group], 0)]), cfg.box_margin)
        inside = [p for p in keep if np.all(_centre(p) >= region[:2]) and np.all(_centre(p) <= region[2:])]
        if _each_found(group, previous, inside, cfg.trust_plain):
            continue  # the plain search read everyone in the group as themselves: keep it
        if masks is None:
            raw = [p.mask(H, W) for p in previous]
            masks = [m >= cfg.mask_threshold for m in raw]
            # Where two masks overlap, the pixel is the own person's only if its skeleton is nearer.
            own = [m >= cfg.mask_threshold for m in split_masks([p.landmarks for p in previous], raw)]
        read = _read_group(image, model, group, previous, masks, own, cfg)
        readings = list(read.values())
        failed = [previous[i] for i in group if i not in read]
        if len(readings) >= len(inside):
            keep = [p for p in keep if not any(p is q for q in inside)] + readings
            held += failed
    return keep, held
