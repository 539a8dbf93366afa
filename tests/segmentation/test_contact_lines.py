"""The colour re-decision of the lines where two people's masks meet (segmentation.contact_lines)."""

from __future__ import annotations

import numpy as np
import pytest

from multiply.segmentation import segment_people
from multiply.segmentation.base import Prompts, Segmentation
from multiply.segmentation.contact_lines import ContactLineConfig, refine_contact_lines

H, W = 48, 64


def _scene(seed: int = 0, right=(40, 70, 200)) -> tuple[np.ndarray, np.ndarray]:
    """A noisy image: background grey, person 0 red on columns 10-31, person 1 (``right``'s
    colour) on columns 32-53, rows 8-39; and the true masks [2, H, W]."""
    rng = np.random.default_rng(seed)
    img = np.full((H, W, 3), 128.0)
    img[8:40, 10:32] = (200, 50, 40)
    img[8:40, 32:54] = right
    img = np.clip(img + rng.normal(0, 8, img.shape), 0, 255).astype(np.uint8)
    truth = np.zeros((2, H, W), bool)
    truth[0, 8:40, 10:32] = True
    truth[1, 8:40, 32:54] = True
    return img, truth


def _shifted(truth: np.ndarray, by: int) -> np.ndarray:
    """The masks with the line between the people moved ``by`` columns into person 1."""
    masks = truth.copy()
    masks[0, 8:40, 32:32 + by] = True
    masks[1, 8:40, 32:32 + by] = False
    return masks


def _wrong(masks: np.ndarray, truth: np.ndarray) -> int:
    return int((masks != truth).any(0).sum())


def test_a_misplaced_line_moves_onto_the_colour_edge_one_pixel_per_round():
    img, truth = _scene()
    masks = _shifted(truth, 2)
    assert _wrong(masks, truth) == 2 * 32
    one = refine_contact_lines(img, masks, ContactLineConfig(rounds=1))
    assert _wrong(one, truth) == 32  # one round moves it by one pixel
    three = refine_contact_lines(img, masks, ContactLineConfig(rounds=3))
    assert _wrong(three, truth) == 0
    assert not (three.sum(0) > 1).any()


def test_lines_between_look_alike_people_and_background_edges_are_kept():
    img, truth = _scene(right=(200, 50, 40))  # both people red: no colour evidence
    masks = _shifted(truth, 2)
    np.testing.assert_array_equal(refine_contact_lines(img, masks), masks)
    img, truth = _scene()
    lone = truth[:1].copy()  # one person: nothing to re-decide
    lone[0, 8:40, 32:35] = True  # even where its mask spills onto blue pixels
    np.testing.assert_array_equal(refine_contact_lines(img, lone), lone)
    # The person / background boundary is not touched: the people's outer edges stay put.
    masks = _shifted(truth, 2)
    masks[0, 8:40, 8:10] = True  # person 0 spills onto the background by two columns
    out = refine_contact_lines(img, masks)
    np.testing.assert_array_equal(out[0, :, :12], masks[0, :, :12])
    assert _wrong(out[:, :, 28:], truth[:, :, 28:]) == 0


def test_off_and_bad_input():
    img, truth = _scene()
    masks = _shifted(truth, 2)
    np.testing.assert_array_equal(refine_contact_lines(img, masks, ContactLineConfig(rounds=0)), masks)
    small = truth.copy()
    small[0, 8:40, 10:32] = False
    small[0, 8:10, 10:12] = True  # a core too small for a colour model: that pair is left alone
    np.testing.assert_array_equal(refine_contact_lines(img, small), small)
    with pytest.raises(ValueError, match="disjoint"):
        refine_contact_lines(img, np.stack([truth[0] | truth[1], truth[1]]))
    np.testing.assert_array_equal(refine_contact_lines(img / 255.0, masks), refine_contact_lines(img, masks))
    with pytest.raises(ValueError, match="masks are"):
        refine_contact_lines(img[:-1], masks)


class _MeshPrompt:
    """The trivial backend: each person's mask prompt is its segmentation (what the meshes say),
    so the test sees exactly what segment_people's contact step changes."""

    name = "mesh-prompt"

    def segment(self, image, prompts: Prompts, key=None) -> Segmentation:
        return Segmentation(prompts.mask.copy(), 1.0)


def test_segment_people_moves_the_line_when_asked():
    img, truth = _scene()
    masks = _shifted(truth, 2)
    prompts = [Prompts(mask=m) for m in masks]
    plain, _ = segment_people(_MeshPrompt(), img, prompts)
    np.testing.assert_array_equal(plain, masks)
    moved, _ = segment_people(_MeshPrompt(), img, prompts, contact_lines=ContactLineConfig())
    assert _wrong(moved, truth) == 0
