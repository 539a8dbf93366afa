"""Left-right flips of a tracked person's reading, undone from the rest of its track.

BlazePose now and then reads a person mirrored: its left landmarks on the person's right side
and the other way round, the skeleton otherwise in place. Measured on the synthetic 3-person
hug (256 px): a person standing alone was read mirrored in frames 9, 29 and 30, 30-32 px off
the truth on average, 2.5-4.2 px once mirrored back (elbows and wrists 66-94 px off), and one
such frame is enough to twist the fitted body round.

Within a track, each reading is compared with the previous observed one (at most
``max_gap`` frames earlier): *swapped* when its mirror image is much closer to that reading
than itself, *same* when it is closer itself, and no link when neither is clearly closer or the
two are too far apart in time. Along each chain of links the readings split into two labellings;
the one most readings share is taken as right and the others are mirrored back. A person read
mirrored throughout (some back views) is therefore left as read: only a minority is changed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from multiply.perception.tracking import Track

# Index of each landmark's mirror partner (BlazePose's 33 landmarks, COCO's 17 keypoints).
BLAZEPOSE_MIRROR = np.array([0, 4, 5, 6, 1, 2, 3, 8, 7, 10, 9, 12, 11, 14, 13, 16, 15, 18, 17, 20, 19,
                             22, 21, 24, 23, 26, 25, 28, 27, 30, 29, 32, 31])
COCO_MIRROR = np.array([0, 2, 1, 4, 3, 6, 5, 8, 7, 10, 9, 12, 11, 14, 13, 16, 15])


@dataclass
class FlipConfig:
    """When a reading counts as mirrored relative to its predecessor."""

    enabled: bool = True
    ratio: float = 0.5  # the mirror image must be at most this fraction of the plain distance
    min_distance: float = 0.05  # ... and the plain distance at least this fraction of the box height
    min_confidence: float = 0.3  # keypoints compared: confident in both readings
    max_gap: int = 2  # frames between two readings that are compared


def _distance(a: np.ndarray, b: np.ndarray, min_confidence: float) -> float | None:
    """Mean pixel distance of the keypoints ([17, 3]) confident in both; None if under 6."""
    both = (a[:, 2] >= min_confidence) & (b[:, 2] >= min_confidence)
    if both.sum() < 6:
        return None
    return float(np.linalg.norm(a[both, :2] - b[both, :2], axis=-1).mean())


def _link(previous: np.ndarray, current: np.ndarray, height: float, cfg: FlipConfig) -> int | None:
    """1 when ``current`` is ``previous`` mirrored, 0 when it is not, None when unclear."""
    plain = _distance(previous, current, cfg.min_confidence)
    mirrored = _distance(previous, current[COCO_MIRROR], cfg.min_confidence)
    if plain is None or mirrored is None:
        return None
    if mirrored <= cfg.ratio * plain and plain >= cfg.min_distance * height:
        return 1
    if plain <= cfg.ratio * mirrored or plain < cfg.min_distance * height:
        return 0
    return None


def mirror(observation) -> None:
    """Swap left and right of one observation in place: its COCO keypoints and, when it came
    from a BlazePose :class:`~multiply.perception.blazepose.Pose`, its landmarks and world
    landmarks (the person mask has no sides)."""
    observation.keypoints = observation.keypoints[COCO_MIRROR]
    pose = observation.ref
    if pose is not None and hasattr(pose, "landmarks"):
        pose.landmarks = pose.landmarks[BLAZEPOSE_MIRROR]
        pose.world = pose.world[BLAZEPOSE_MIRROR]


def undo_flips(tracks: list[Track], config: FlipConfig | None = None) -> list[tuple[int, int]]:
    """Mirror back the minority readings of each linked chain (module docstring), in place;
    returns the (track id, frame) pairs changed."""
    cfg = config or FlipConfig()
    changed: list[tuple[int, int]] = []
    if not cfg.enabled:
        return changed
    for track in tracks:
        frames = sorted(track.frames)
        chains: list[list[tuple[int, int]]] = []  # per chain: (frame, parity)
        for i, f in enumerate(frames):
            link = None
            if i > 0 and f - frames[i - 1] <= cfg.max_gap:
                prev, cur = track.frames[frames[i - 1]], track.frames[f]
                height = float(cur.box[3] - cur.box[1])
                link = _link(prev.keypoints, cur.keypoints, height, cfg)
            if link is None:
                chains.append([(f, 0)])
            else:
                chains[-1].append((f, chains[-1][-1][1] ^ link))
        for chain in chains:
            odd = [f for f, parity in chain if parity]
            if 2 * len(odd) > len(chain):  # the first reading was the mirrored one
                odd = [f for f, parity in chain if not parity]
            if 2 * len(odd) == len(chain):
                continue  # no majority: leave the chain as read
            for f in odd:
                mirror(track.frames[f])
                changed.append((track.id, f))
    return changed
