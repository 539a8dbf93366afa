"""The GrabCut ``prompted`` backend on synthetic scenes: a textured disc on a noisy background."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from multiply.progress import MultiplyError
from multiply.segmentation import PromptedSegmenter, Prompts, make_segmenter
from multiply.segmentation.base import mask_iou


def disc_scene(h: int = 160, w: int = 200, r: float = 45.0, seed: int = 0):
    """Noisy grey background with a red, striped, noisy disc centred in the image."""
    rng = np.random.default_rng(seed)
    img = rng.integers(70, 150, (h, w, 3)).astype(np.int32)
    ys, xs = np.mgrid[0:h, 0:w] + 0.5
    cx, cy = w / 2, h / 2
    truth = (xs - cx) ** 2 + (ys - cy) ** 2 < r**2
    stripes = 25 * ((xs.astype(int) // 6) % 2)
    tex = np.stack([190 + stripes, 40 + stripes // 2, 50 + 0 * stripes], axis=-1)
    tex = tex + rng.integers(-20, 20, (h, w, 3))
    img[truth] = tex[truth]
    return np.clip(img, 0, 255).astype(np.uint8), truth


def coarse(mask: np.ndarray, grow: int = 9, shift: int = 5) -> np.ndarray:
    """A mesh-mask-like prompt: the truth dilated and shifted."""
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * grow + 1, 2 * grow + 1))
    return np.roll(cv2.dilate(mask.astype(np.uint8), k).astype(bool), shift, axis=1)


def test_mask_and_point_prompts_improve_on_the_mask_prompt():
    img, truth = disc_scene()
    img[5:30, 150:195] = img[60:85, 80:125]  # a red distractor (a copy of part of the disc)
    prompt = coarse(truth)
    prompts = Prompts(
        mask=prompt, positive=[[100, 80], [80, 70], [115, 95]], negative=[[10, 10], [190, 150]]
    )
    out = PromptedSegmenter().segment(img, prompts)
    assert out.mask.shape == truth.shape and out.mask.dtype == bool
    before, after = mask_iou(prompt, truth), mask_iou(out.mask, truth)
    assert before < 0.75 and after > 0.92 and after > before + 0.15
    assert not out.mask[5:30, 150:195].any()
    assert out.score == pytest.approx(mask_iou(out.mask, prompt))


def add_occluder(img: np.ndarray, x0: int, x1: int, seed: int = 0) -> np.ndarray:
    """Another person in front: a noisy blue band over columns ``x0..x1`` (returns its mask)."""
    rng = np.random.default_rng(seed)
    occ = np.zeros(img.shape[:2], bool)
    occ[:, x0:x1] = True
    blue = np.array([40, 70, 190]) + rng.integers(-20, 20, (int(occ.sum()), 3))
    img[occ] = np.clip(blue, 0, 255).astype(np.uint8)
    return occ


def test_negative_points_and_exclude_are_background():
    img, truth = disc_scene()
    exclude = add_occluder(img, 40, 85)  # another person's mesh over the left of the disc
    neg = np.array([[120.0, 80.0]])  # a negative point inside the disc
    out = PromptedSegmenter().segment(
        img, Prompts(mask=coarse(truth), negative=neg, exclude=exclude)
    )
    assert not (out.mask & exclude).any()
    assert not out.mask[79:82, 119:122].any()  # the point's pixel and its 8 neighbours
    visible = truth & ~exclude
    assert mask_iou(out.mask, visible) > 0.9


def test_collapse_guard_falls_back_to_the_prompt():
    """``exclude`` covering part of the person in the person's own colours poisons GrabCut's
    background model; the guard returns the (constrained) prompt with a low score."""
    img, truth = disc_scene()
    exclude = np.zeros_like(truth)
    exclude[:, :85] = True
    seg = PromptedSegmenter()
    out = seg.segment(img, Prompts(mask=coarse(truth), exclude=exclude))
    assert not (out.mask & exclude).any()
    assert mask_iou(out.mask, truth & ~exclude) > 0.6 and out.score < seg.config.min_agreement


def test_box_only_prompt():
    img, truth = disc_scene(seed=1)
    out = PromptedSegmenter().segment(img, Prompts(box=(45, 25, 155, 135)))
    assert mask_iou(out.mask, truth) > 0.9
    assert 0.0 <= out.score <= 1.0 and out.score > 0.6


def test_prior_only_prompt():
    img, truth = disc_scene(seed=2)
    prior = cv2.GaussianBlur(coarse(truth, grow=4, shift=3).astype(np.float32), (0, 0), 4)
    out = PromptedSegmenter().segment(img, Prompts(prior=prior))
    assert mask_iou(out.mask, truth) > 0.9


def test_points_only_and_no_prompt():
    img, truth = disc_scene(seed=3)
    seg = PromptedSegmenter()
    out = seg.segment(img, Prompts(positive=[[100, 80], [90, 70]]))
    assert out.mask[80, 100] and out.mask[70, 90] and 0.0 <= out.score <= 1.0
    empty = seg.segment(img, Prompts())
    assert not empty.mask.any() and empty.score == 0.0


def test_downscaled_work_frame_keeps_constraints_at_full_resolution():
    img, truth = disc_scene(h=480, w=640, r=150.0, seed=4)
    exclude = add_occluder(img, 150, 250)
    seg = PromptedSegmenter()
    seg.config.max_side = 160
    neg = [[400.0, 240.0]]
    out = seg.segment(
        img,
        Prompts(
            mask=coarse(truth, grow=20, shift=10),
            positive=[[320, 240]],
            negative=neg,
            exclude=exclude,
        ),
    )
    assert not (out.mask & exclude).any() and out.mask[240, 320] and not out.mask[240, 400]
    assert mask_iou(out.mask, truth & ~exclude) > 0.9


def test_deterministic_and_checks_shapes():
    img, truth = disc_scene()
    seg = make_segmenter("prompted", iterations=3)
    assert seg.config.iterations == 3
    a = seg.segment(img, Prompts(mask=coarse(truth)))
    b = seg.segment(img, Prompts(mask=coarse(truth)))
    assert np.array_equal(a.mask, b.mask)
    with pytest.raises(ValueError):
        seg.segment(img, Prompts(mask=truth[:-1]))


def test_make_segmenter_rejects_unknown_names_and_settings():
    with pytest.raises(MultiplyError) as info:
        make_segmenter("nope")
    assert info.value.code == "invalid_options"
    with pytest.raises(MultiplyError) as info:
        make_segmenter("prompted", iterationz=3)
    assert info.value.code == "invalid_options" and "iterationz" in info.value.message


def test_prompts_drop_non_finite_points():
    p = Prompts(positive=[[1.0, 2.0], [np.nan, 3.0]], negative=np.zeros((0, 2)), box=(9, 8, 1, 2))
    assert p.positive.tolist() == [[1.0, 2.0]] and p.negative.shape == (0, 2)
    assert p.box == (1.0, 2.0, 9.0, 8.0)  # corners sorted


def test_confident_prior_is_definite_foreground_where_colours_mislead():
    """Half the disc takes the background's colours: GrabCut alone drops it, a confident prior keeps it."""
    img, truth = disc_scene()
    rng = np.random.default_rng(1)
    ys, xs = np.mgrid[0 : truth.shape[0], 0 : truth.shape[1]]
    camouflaged = truth & (xs < truth.shape[1] / 2)
    img[camouflaged] = rng.integers(70, 150, (int(camouflaged.sum()), 3))
    prior = truth.astype(np.float32) * 0.9
    off = PromptedSegmenter(PromptedSegmenter().config.__class__(prior_definite=None)).segment(img, Prompts(prior=prior))
    on = PromptedSegmenter().segment(img, Prompts(prior=prior))
    assert PromptedSegmenter().config.prior_definite is not None  # the default uses it
    assert mask_iou(on.mask, truth) > 0.95
    assert mask_iou(on.mask, truth) > mask_iou(off.mask, truth) + 0.1
    assert on.mask[camouflaged].mean() > 0.95
