"""The static-camera background plate and the prompted segmenter's use of it.

A clip is a fixed textured backdrop with a disc ("person") moving across it; the masks given to
the plate are the disc's true masks, grown and shifted like rendered meshes would be.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch

from multiply.segmentation import PromptedSegmenter, Prompts
from multiply.segmentation.base import mask_iou
from multiply.segmentation.plate import BackgroundPlate, PlateConfig, cameras_static
from multiply.segmentation.prompted import PromptedConfig

H, W, F, R = 96, 160, 8, 18


def backdrop(seed: int = 0) -> np.ndarray:
    """Noisy brick-like texture in reds and greys."""
    rng = np.random.default_rng(seed)
    img = rng.integers(90, 160, (H, W, 3)).astype(np.int32)
    ys, xs = np.mgrid[0:H, 0:W]
    img[..., 0] += 60 * (((xs // 12) + (ys // 6)) % 2)
    return np.clip(img, 0, 255).astype(np.uint8)


def clip(seed: int = 0):
    """Frames [F, H, W, 3] of a disc moving left to right over the backdrop, and its masks."""
    rng = np.random.default_rng(seed + 1)
    back = backdrop(seed)
    ys, xs = np.mgrid[0:H, 0:W] + 0.5
    frames, masks = [], []
    for f in range(F):
        cx = 25 + f * (W - 50) / (F - 1)
        m = (xs - cx) ** 2 + (ys - H / 2) ** 2 < R**2
        img = back.copy()
        # The person: half blue, half coloured like the backdrop's bright bricks (GrabCut's weak spot).
        tex = np.where((xs < cx)[..., None], [40, 60, 190], [200, 120, 120]) + rng.integers(-15, 15, (H, W, 3))
        img[m] = np.clip(tex[m], 0, 255)
        frames.append(img)
        masks.append(m)
    return np.stack(frames).astype(np.uint8), np.stack(masks), back


def prompt_mask(m: np.ndarray) -> np.ndarray:
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (7, 7))
    return np.roll(cv2.dilate(m.astype(np.uint8), k).astype(bool), 3, axis=1)


def test_plate_recovers_the_backdrop_where_it_was_ever_uncovered():
    frames, masks, back = clip()
    plate = BackgroundPlate.estimate(frames, np.stack([prompt_mask(m) for m in masks]), PlateConfig(exclude_px=2))
    assert plate.known.mean() > 0.95  # the disc moved: nearly every pixel was uncovered somewhere
    err = np.abs(plate.image - back.astype(np.float32)).max(-1)[plate.known]
    assert np.median(err) == 0 and np.percentile(err, 99) < 1.0
    diff = plate.difference(frames[3])
    assert np.nanmedian(diff[masks[3]]) > 40  # the person stands out ...
    assert np.nanmedian(diff[~masks[3] & plate.known]) < 1  # ... the backdrop does not
    assert np.isnan(diff[~plate.known]).all()


def test_pixels_never_uncovered_are_unknown():
    frames, masks, _ = clip()
    still = np.repeat(masks[:1], F, axis=0)  # the person never moves
    frames_still = np.repeat(frames[:1], F, axis=0)
    plate = BackgroundPlate.estimate(frames_still, still, PlateConfig(exclude_px=2, min_frames=3))
    assert not plate.known[masks[0]].any()
    assert np.isnan(plate.difference(frames_still[0])[masks[0]]).all()


def test_a_person_who_hardly_moves_still_gets_a_plate_around_them():
    """People who barely move (a hug) leave the ring within ``exclude_px`` of their masks covered
    in every frame; the fallback margins give that ring its backdrop from the frames that uncover
    it by less, and leave the pixels inside every frame's mask unknown."""
    _, masks, back = clip()
    shifts = [-2, -1, 0, 1, 2, 1, 0, -1]  # a sway of a couple of pixels
    still = np.stack([np.roll(masks[3], s, axis=1) for s in shifts])
    frames = np.repeat(back[None], F, axis=0)
    frames[still] = [40, 60, 190]
    dist = cv2.distanceTransform((~still.any(0)).astype(np.uint8), cv2.DIST_L2, 3)
    ring = (dist > 0) & (dist <= 4)  # outside every frame's person, within exclude_px of one
    wide = BackgroundPlate.estimate(frames, still, PlateConfig(exclude_px=4, fallback_px=()))
    tiered = BackgroundPlate.estimate(frames, still, PlateConfig(exclude_px=4, fallback_px=(2, 1)))
    assert wide.known[ring].mean() < 0.5
    assert tiered.known[ring].mean() > 0.9
    assert tiered.known[wide.known].all()
    assert np.array_equal(tiered.image[wide.known], wide.image[wide.known])  # the wide margin's values stand
    err = np.abs(tiered.image - back.astype(np.float32)).max(-1)
    assert err[ring & tiered.known].max() == 0  # the ring's plate is the backdrop, not the person
    assert not tiered.known[still.all(0)].any()  # covered in every frame: still unknown


def test_a_moved_camera_gets_no_cue():
    frames, masks, _ = clip()
    people = np.stack([prompt_mask(m) for m in masks])
    plate = BackgroundPlate.estimate(frames, people, PlateConfig(exclude_px=2))
    assert plate.cue(frames[2], people[2]) is not None
    shifted = np.roll(frames[2], 7, axis=1)  # the whole view panned by 7 px
    assert plate.residual(shifted, np.roll(people[2], 7, axis=1)) > plate.config.max_residual
    assert plate.cue(shifted, np.roll(people[2], 7, axis=1)) is None


def test_cameras_static():
    K = torch.eye(3).expand(4, 3, 3).clone()
    R = torch.eye(3).expand(4, 3, 3).clone()
    t = torch.zeros(4, 3)
    assert cameras_static(K, R, t)
    t[2, 0] = 0.01
    assert not cameras_static(K, R, t)


def test_plate_cue_lifts_a_person_coloured_like_the_backdrop():
    frames, masks, _ = clip()
    people = np.stack([prompt_mask(m) for m in masks])
    plate = BackgroundPlate.estimate(frames, people, PlateConfig(exclude_px=2))
    f = 4
    prompts = dict(mask=people[f])
    without = PromptedSegmenter().segment(frames[f], Prompts(**prompts)).mask
    cue = plate.cue(frames[f], people[f])
    with_plate = PromptedSegmenter().segment(frames[f], Prompts(**prompts, plate_diff=cue)).mask
    before, after = mask_iou(without, masks[f]), mask_iou(with_plate, masks[f])
    assert before < 0.7 and after > 0.95, (before, after)  # GrabCut alone keeps only the blue half
    # Hard prompts still win: an exclude region stays background whatever the plate says.
    ex = np.zeros((H, W), bool)
    ex[:, : int(masks[f].nonzero()[1].mean())] = True
    out = PromptedSegmenter().segment(frames[f], Prompts(**prompts, plate_diff=cue, exclude=ex)).mask
    assert not (out & ex).any()


def shadowed_clip(seed: int = 0):
    """:func:`clip` with a cast shadow: the backdrop darkened to 55 % in a band below-right of
    the disc, moving with it (what a person's shadow does)."""
    frames, masks, back = clip(seed)
    ys, xs = np.mgrid[0:H, 0:W] + 0.5
    shadows = []
    for f in range(F):
        cx = 25 + f * (W - 50) / (F - 1)
        band = (np.abs(xs - cx - 14) < 12) & (ys > H / 2 + 6) & (ys < H / 2 + 30) & ~masks[f]
        frames[f][band] = (back[band] * 0.55).astype(np.uint8)
        shadows.append(band)
    return frames, masks, np.stack(shadows)


def test_a_cast_shadow_carries_no_foreground_cue():
    frames, masks, shadows = shadowed_clip()
    people = np.stack([prompt_mask(m) for m in masks])
    f = 4
    ring = cv2.dilate(people[f].astype(np.uint8), np.ones((25, 25), np.uint8)).astype(bool)
    assert (shadows[f] & ring).sum() > 100  # the shadow lies where the segmenter may grow
    outputs = {}
    for on in (False, True):
        plate = BackgroundPlate.estimate(frames, people, PlateConfig(exclude_px=2, shadow=on))
        cue = plate.cue(frames[f], people[f])
        if on:
            assert np.isnan(cue[shadows[f] & plate.known]).mean() > 0.95  # the shadow: no cue
            assert np.isnan(cue[masks[f] & plate.known]).mean() < 0.05  # the person keeps it
        outputs[on] = PromptedSegmenter().segment(frames[f], Prompts(mask=people[f], plate_diff=cue)).mask
    taken = {on: (out & shadows[f]).sum() / shadows[f].sum() for on, out in outputs.items()}
    assert taken[False] > 0.3 and taken[True] < 0.05, taken  # without the test the shadow joins the person
    assert mask_iou(outputs[True], masks[f]) > 0.9


def test_pixels_that_vary_by_themselves_carry_a_weaker_cue():
    frames, masks, _ = clip()
    rng = np.random.default_rng(5)
    patch = np.zeros((H, W), bool)
    patch[5:25, 60:100] = True  # flickering backdrop (leaves in the wind), never covered by the disc
    frames = frames.copy()
    for f in range(F):
        frames[f][patch] = np.clip(frames[f][patch].astype(int) + rng.integers(-70, 71, (patch.sum(), 1)), 0, 255)
    people = np.stack([prompt_mask(m) for m in masks])
    f = 4
    raw = BackgroundPlate.estimate(frames, people, PlateConfig(exclude_px=2, spread_k=0.0, shadow=False)).cue(frames[f], people[f])
    cue = BackgroundPlate.estimate(frames, people, PlateConfig(exclude_px=2, shadow=False)).cue(frames[f], people[f])
    fg = PromptedConfig().plate_fg
    before, after = (raw[patch] > fg).mean(), (cue[patch] > fg).mean()
    assert before > 0.2 and after < before / 5, (before, after)  # flicker alone passes the threshold; less its spread, rarely
    assert np.nanmedian(cue[masks[f]]) > fg  # the person still does
