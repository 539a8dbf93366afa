"""Person-mask priors from known bodies: ROI geometry, the body split, and BlazePose on rendered people."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from multiply.perception.mask_prior import body_roi, mask_prior_from_bodies, split_by_bodies


def _upright_keypoints(cx: float, top: float, bottom: float) -> np.ndarray:
    """COCO-17 keypoints of an upright stick figure between image rows ``top`` and ``bottom``."""
    kp = np.zeros((17, 2))
    h = bottom - top
    kp[:5] = [cx, top + 0.05 * h]  # face
    kp[[5, 6]] = [[cx - 0.1 * h, top + 0.2 * h], [cx + 0.1 * h, top + 0.2 * h]]  # shoulders
    kp[[7, 8, 9, 10]] = [[cx - 0.15 * h, top + 0.35 * h]] * 2 + [[cx + 0.15 * h, top + 0.35 * h]] * 2
    kp[[11, 12]] = [[cx - 0.06 * h, top + 0.5 * h], [cx + 0.06 * h, top + 0.5 * h]]  # hips
    kp[[13, 14, 15, 16]] = [[cx - 0.06 * h, top + 0.75 * h], [cx + 0.06 * h, top + 0.75 * h],
                            [cx - 0.06 * h, bottom], [cx + 0.06 * h, bottom]]
    return kp


def test_body_roi_is_centred_on_the_hips_upright_and_holds_the_body() -> None:
    kp = _upright_keypoints(100.0, 20.0, 220.0)
    roi = body_roi(kp)
    assert roi.cx == pytest.approx(100.0) and roi.cy == pytest.approx(120.0)
    assert roi.angle == pytest.approx(0.0, abs=1e-9)  # torso points up: no rotation
    assert roi.size / 2 >= 100.0  # half side reaches head and feet from the hips
    lying = _upright_keypoints(100.0, 20.0, 220.0)[:, ::-1]  # x <-> y: the torso points left
    assert abs(body_roi(lying).angle) == pytest.approx(np.pi / 2, abs=1e-6)


def test_split_by_bodies_gives_each_pixel_to_the_nearest_silhouette() -> None:
    union = np.zeros((40, 60), np.float32)
    union[10:30, 5:55] = 1.0
    bodies = np.zeros((2, 40, 60), bool)
    bodies[0, 12:28, 8:20] = True
    bodies[1, 12:28, 40:52] = True
    out = split_by_bodies(union, bodies)
    assert out.shape == (2, 40, 60)
    np.testing.assert_allclose(out.sum(0), union, atol=1e-5)  # a partition of the union
    assert out[0, 20, 10] > 0.99 and out[1, 20, 45] > 0.99
    assert out[0, 20, 25] > out[1, 20, 25] and out[1, 20, 35] > out[0, 20, 35]
    assert (out[:, 0] == 0).all()  # nothing outside the union
    single = split_by_bodies(union, bodies[:1])
    np.testing.assert_array_equal(single[0], union)


def test_prior_from_ground_truth_bodies_covers_each_person(two_people: Path, blazepose) -> None:
    from multiply.synthetic import load_ground_truth
    from multiply.video.decode import decode

    frames = decode(two_people / "video.mp4").frames[:2]  # the shared scene's first two frames
    gt = load_ground_truth(two_people)
    ids = gt.main.masks()[:2]  # [F, H, W] 0 background, p + 1 person p
    kp = gt.keypoints.coco2d[:2]  # [F, P, 17, 2]
    sil = np.stack([ids == p + 1 for p in range(2)], axis=1)
    prior = mask_prior_from_bodies(frames, kp, sil, blazepose)
    assert prior.shape == (2, 2, 256, 256) and prior.dtype == np.float32
    for f in range(2):
        for p in range(2):
            m, g = prior[f, p] > 0.5, sil[f, p]
            iou = (m & g).sum() / (m | g).sum()
            assert iou > 0.6, (f, p, iou)
