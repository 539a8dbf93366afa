"""People in contact read one at a time: grouping, isolation, and a rendered hug end to end."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from multiply.perception.contact import contact_groups, isolated_image


def test_contact_groups_are_transitive_and_skip_loners() -> None:
    boxes = [
        np.array([0.0, 0.0, 10.0, 10.0]),
        np.array([10.5, 0.0, 20.0, 10.0]),  # touches box 0 once both are grown by 10 %
        np.array([20.5, 0.0, 30.0, 10.0]),  # touches box 1 only: same group through it
        np.array([100.0, 100.0, 110.0, 110.0]),  # alone
    ]
    assert contact_groups(boxes, 0.1) == [[0, 1, 2]]
    assert contact_groups(boxes, 0.0) == []  # without the margin nobody overlaps


def test_isolated_image_paints_the_others_but_not_the_own_person() -> None:
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (40, 40, 3), dtype=np.uint8)
    own = np.zeros((40, 40), bool)
    own[10:30, 5:20] = True
    others = np.zeros((40, 40), bool)
    others[10:30, 15:35] = True  # overlaps the own person in columns 15-19
    out, painted = isolated_image(image, own, others, 0, "grey")
    assert (out[painted] == 128).all() and painted.sum() == 20 * 15
    assert np.array_equal(out[own], image[own])  # the overlap stays the own person's
    assert np.array_equal(out[~painted], image[~painted])
    grown, painted_grown = isolated_image(image, own, others, 2, "grey")
    assert painted_grown.sum() > painted.sum() and not (painted_grown & own).any()
    inpainted, same = isolated_image(image, own, others, 0, "inpaint")
    assert np.array_equal(same, painted) and np.array_equal(inpainted[~painted], image[~painted])


@pytest.fixture(scope="module")
def hug(tmp_path_factory, anny) -> Path:
    """Two rendered people walking into an embrace: 12 frames at 5 fps, 256 px; they touch
    from about the second frame and overlap heavily in the image from the fourth."""
    synthetic = pytest.importorskip("multiply.synthetic")
    out = tmp_path_factory.mktemp("hug")
    return synthetic.synth(out, people=2, frames=12, size=256, seed=0, motion="hug", fps=5.0, model=anny)


def _person_frames_found(per, gt, tolerance_px: float = 10.0) -> int:
    """(frame, person) slots where some observed track's visible keypoints are within tolerance."""
    uv, vis = gt.keypoints.coco2d, gt.keypoints.coco_visible > 0
    found = 0
    for f in range(uv.shape[0]):
        for q in range(uv.shape[1]):
            d = [np.median(np.linalg.norm(per.keypoints[f, p, vis[f, q], :2] - uv[f, q, vis[f, q]], axis=-1))
                 for p in range(per.num_people) if per.observed[f, p]]
            found += bool(d) and min(d) < tolerance_px
    return found


def test_both_people_are_read_through_an_embrace(hug: Path, blazepose) -> None:
    from multiply.perception import perceive
    from multiply.perception.contact import ContactConfig
    from multiply.perception.perceive import PerceptionConfig
    from multiply.synthetic import load_ground_truth
    from multiply.video.decode import decode

    frames = decode(hug / "video.mp4").frames
    gt = load_ground_truth(hug)
    slots = 2 * len(frames)
    plain = perceive(frames, people=2, model=blazepose, config=PerceptionConfig(contact=ContactConfig(enabled=False)))
    isolated = perceive(frames, people=2, model=blazepose)
    found_plain, found = _person_frames_found(plain, gt), _person_frames_found(isolated, gt)
    # Measured: 14 / 24 without (one skeleton read across both people once they overlap),
    # 23 / 24 with the others painted out.
    assert found >= slots - 3, (found, found_plain)
    assert found > found_plain + 4, (found, found_plain)
    assert isolated.observed.sum(0).min() >= len(frames) - 2


def _pose_with_mask(mask: np.ndarray, score: float):
    from multiply.perception.blazepose import Pose
    from multiply.perception.roi import Roi

    pose = Pose(np.zeros((33, 5)), np.zeros((2, 2)), np.zeros((33, 3)), score, Roi(0.0, 0.0, 1.0),
                np.zeros((256, 256), np.float32))
    pose.set_mask(mask.astype(np.float32))
    return pose


def test_distinct_people_drops_second_readings_of_one_person() -> None:
    from multiply.perception.contact import ContactConfig, distinct_people

    a = np.zeros((50, 50), bool)
    a[5:45, 5:20] = True  # a person
    half = np.zeros((50, 50), bool)
    half[25:45, 5:20] = True  # the same person's legs, read again from another ROI
    b = np.zeros((50, 50), bool)
    b[5:45, 18:35] = True  # a second person touching the first (2 columns shared)
    poses = [_pose_with_mask(half, 0.6), _pose_with_mask(a, 0.9), _pose_with_mask(b, 0.8)]
    kept = distinct_people(poses, 50, 50, ContactConfig())
    assert [p.score for p in kept] == [0.9, 0.8]  # best first, the double gone, the neighbour kept


def test_a_failed_isolated_reading_is_retried_on_a_rescaled_roi(hug: Path, blazepose) -> None:
    """The retry keeps the best reading on the ROI scaled by the configured factors that is
    still like the member's last pose, and nothing when none is."""
    from dataclasses import replace

    from multiply.perception.blazepose import keypoint_similarity
    from multiply.perception.contact import ContactConfig, _retry
    from multiply.video.decode import decode

    image = decode(hug / "video.mp4").frames[0]  # the two people apart
    last = blazepose.find(image)[0]
    roi = last.next_roi(blazepose.config.roi_scale)
    cfg = ContactConfig(retry_scales=(0.85, 1.3))
    got = _retry(image, blazepose, roi, last, cfg)
    assert got is not None and got.score >= cfg.min_score and keypoint_similarity(last, got) >= cfg.still_same
    scores = [p.score for s in cfg.retry_scales if (p := blazepose.landmarks(image, replace(roi, size=roi.size * s))) is not None
              and keypoint_similarity(last, p) >= cfg.still_same]
    assert got.score == max(scores)
    assert _retry(image, blazepose, roi, last, replace(cfg, still_same=1.01)) is None  # nothing is that alike
    assert _retry(image, blazepose, roi, last, replace(cfg, retry_scales=())) is None
