"""Left-right mirrored readings within a track are found from their neighbours and undone."""

from __future__ import annotations

import numpy as np

from multiply.perception.flips import BLAZEPOSE_MIRROR, COCO_MIRROR, FlipConfig, mirror, undo_flips
from multiply.perception.tracking import Observation, Track


def _skeleton(f: int) -> np.ndarray:
    """A front-facing person's COCO-17 keypoints [17, 3] in pixels, drifting right 2 px a frame:
    left joints at +x of the centre line, right joints at -x, the arms held out to the sides."""
    x = np.array([0, 4, -4, 8, -8, 20, -20, 34, -34, 50, -50, 12, -12, 13, -13, 14, -14], float)
    y = np.array([0, -4, -4, -2, -2, 20, 20, 30, 30, 40, 40, 80, 80, 120, 120, 160, 160], float)
    return np.stack([100 + 2 * f + x, 50 + y, np.full(17, 0.9)], axis=1)


class _Pose:  # the parts of a BlazePose reading that have sides
    def __init__(self) -> None:
        self.landmarks = np.arange(33 * 5, dtype=float).reshape(33, 5)
        self.world = np.arange(33 * 3, dtype=float).reshape(33, 3)


def _track(mirrored: set[int], frames: int = 12) -> Track:
    track = Track(7)
    for f in range(frames):
        kp = _skeleton(f)
        track.frames[f] = Observation(np.array([40.0, 40.0, 160.0, 220.0]), kp[COCO_MIRROR] if f in mirrored else kp,
                                      np.ones(4) / 4, 0.9, _Pose())
    return track


def test_isolated_and_consecutive_mirrored_readings_are_undone() -> None:
    track = _track({3, 7, 8})
    changed = undo_flips([track])
    assert sorted(changed) == [(7, 3), (7, 7), (7, 8)]
    for f in range(12):
        assert np.allclose(track.frames[f].keypoints, _skeleton(f))
    assert np.array_equal(track.frames[3].ref.landmarks, np.arange(33 * 5, dtype=float).reshape(33, 5)[BLAZEPOSE_MIRROR])
    assert np.array_equal(track.frames[2].ref.landmarks, np.arange(33 * 5, dtype=float).reshape(33, 5))


def test_the_majority_labelling_wins_even_when_the_first_reading_is_mirrored() -> None:
    track = _track({0})
    assert undo_flips([track]) == [(7, 0)]
    assert np.allclose(track.frames[0].keypoints, _skeleton(0))


def test_a_person_read_mirrored_throughout_is_left_as_read_and_disabled_does_nothing() -> None:
    everywhere = _track(set(range(12)))
    assert undo_flips([everywhere]) == []
    assert np.allclose(everywhere.frames[5].keypoints, _skeleton(5)[COCO_MIRROR])
    track = _track({4})
    assert undo_flips([track], FlipConfig(enabled=False)) == []
    assert np.allclose(track.frames[4].keypoints, _skeleton(4)[COCO_MIRROR])


def test_a_gap_longer_than_the_limit_breaks_the_chain() -> None:
    """Readings far apart in time are not compared: a mirrored reading alone across a gap (a
    chain of one) is its own majority and stays."""
    track = _track(set(), frames=6)
    late = Observation(np.array([40.0, 40.0, 160.0, 220.0]), _skeleton(9)[COCO_MIRROR], np.ones(4) / 4, 0.9, _Pose())
    track.frames[9] = late
    assert undo_flips([track], FlipConfig(max_gap=2)) == []
    assert undo_flips([track], FlipConfig(max_gap=4)) == [(7, 9)]


def test_mirror_swaps_sides_in_place() -> None:
    obs = Observation(np.zeros(4), _skeleton(0), np.ones(4) / 4, 0.9, _Pose())
    mirror(obs)
    assert np.allclose(obs.keypoints[5], _skeleton(0)[6]) and np.allclose(obs.keypoints[0], _skeleton(0)[0])
    assert np.array_equal(obs.ref.world[11], np.arange(33 * 3, dtype=float).reshape(33, 3)[12])
