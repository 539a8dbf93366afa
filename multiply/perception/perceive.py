"""``perceive(frames, people)``: every person in a clip, tracked, with keypoints and mask priors.

Per frame, BlazePose finds people from its detector (whole frame and tiles) and from the ROIs
its landmarks gave in the previous frame (tracking mode); the observations are then linked
into tracks with stable ids (:mod:`multiply.perception.tracking`). Frames inside a track's span
where the person was not found are interpolated (box and keypoints linearly, the mask moved
and scaled with the box from the nearest sighting); frames outside it have zero keypoint
confidence and an empty mask.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from multiply.perception.blazepose import BlazePose, BlazePoseConfig, Pose
from multiply.perception.contact import ContactConfig, read_in_contact
from multiply.perception.flips import FlipConfig, undo_flips
from multiply.perception.keypoints import blazepose_to_coco
from multiply.perception.skeleton import split_masks
from multiply.perception.tracking import (
    Observation,
    Track,
    TrackerConfig,
    interpolate,
    track_people,
)
from multiply.progress import MultiplyError

HUE_BINS, SAT_BINS, VAL_BINS = 16, 4, 4


@dataclass
class PerceptionConfig:
    """Settings of the perception front-end."""

    blazepose: BlazePoseConfig = field(default_factory=BlazePoseConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    track_rois: bool = True  # add ROIs from the previous frame's landmarks (tracking mode)
    contact: ContactConfig = field(default_factory=ContactConfig)  # people in contact read one at a time
    flips: FlipConfig = field(default_factory=FlipConfig)  # left-right mirrored readings undone per track


@dataclass
class Perception:
    """P tracked people over F frames of an H x W clip (frames first, people second)."""

    ids: list[int]  # [P] track ids
    boxes: np.ndarray  # [F, P, 4] x0, y0, x1, y1 pixels
    keypoints: np.ndarray  # [F, P, 17, 3] COCO-17 x, y (pixels), confidence (0: unknown)
    masks: np.ndarray  # [F, P, H, W] float32 person-mask prior in [0, 1]
    observed: np.ndarray  # [F, P] bool: found in that frame (not interpolated or absent)
    landmarks: np.ndarray  # [F, P, 33, 5] BlazePose x, y, z, visibility, presence (0 if not observed)
    world_landmarks: np.ndarray  # [F, P, 33, 3] metres (0 if not observed)
    scores: np.ndarray  # [F, P] pose score (0 if not observed)

    @property
    def num_frames(self) -> int:
        return self.boxes.shape[0]

    @property
    def num_people(self) -> int:
        return len(self.ids)

    @property
    def image_size(self) -> tuple[int, int]:
        return self.masks.shape[2], self.masks.shape[3]

    def present(self) -> np.ndarray:
        """[F, P] bool: the person has data (observed or interpolated) in that frame."""
        return self.keypoints[..., 2].max(-1) > 0

    def to_json(self) -> dict:
        """The ``tracks.json`` object: per person, the frames it has data in, boxes, keypoints."""
        people = []
        for p, pid in enumerate(self.ids):
            frames = [int(f) for f in np.nonzero(self.present()[:, p])[0]]
            people.append({
                "id": int(pid),
                "frames": frames,
                "observed": [bool(self.observed[f, p]) for f in frames],
                "boxes": [np.round(self.boxes[f, p], 2).tolist() for f in frames],
                "keypoints": [np.round(self.keypoints[f, p], 3).tolist() for f in frames],
            })  # fmt: skip
        return {"num_frames": int(self.num_frames), "image_size": list(self.image_size), "people": people}


def appearance(image: np.ndarray, mask: np.ndarray, box: np.ndarray) -> np.ndarray:
    """Hue-saturation-value histogram (normalised) of the person's pixels: mask > 0.5, else the box."""
    sel = (mask > 0.5).astype(np.uint8)
    if sel.sum() < 16:
        sel = np.zeros(image.shape[:2], np.uint8)
        x0, y0, x1, y1 = np.clip(np.round(box), 0, [image.shape[1], image.shape[0]] * 2).astype(int)
        sel[y0:max(y1, y0 + 1), x0:max(x1, x0 + 1)] = 1
    hsv = cv2.cvtColor(image, cv2.COLOR_RGB2HSV)
    hist = cv2.calcHist([hsv], [0, 1, 2], sel, [HUE_BINS, SAT_BINS, VAL_BINS], [0, 180, 0, 256, 0, 256]).ravel()
    return hist / max(hist.sum(), 1e-12)


def perception_config(landmark_model: str = "full") -> PerceptionConfig:
    """The default settings with the named BlazePose landmark model; ``invalid_options`` for
    a name that is not one (checked before any video is decoded)."""
    from multiply.perception.assets import LANDMARK_MODELS

    if landmark_model not in LANDMARK_MODELS:
        raise MultiplyError("invalid_options", f"unknown landmark model {landmark_model!r}; use one of {sorted(LANDMARK_MODELS)}")
    return PerceptionConfig(blazepose=BlazePoseConfig(landmark_model=landmark_model))


def find_people(frames: np.ndarray, model: BlazePose, track_rois: bool = True,
                contact: ContactConfig | None = None) -> list[list[Pose]]:
    """BlazePose on every frame, seeding each frame with the previous frame's ROIs; people
    whose boxes touched in the previous frame are read again one at a time
    (:mod:`multiply.perception.contact`)."""
    cfg = contact or ContactConfig()
    out: list[list[Pose]] = []
    tracked, previous, age = [], [], {}
    for image in frames:
        poses = model.find(image, tracked if track_rois else [])
        poses, held = read_in_contact(image, model, previous, poses, cfg)
        held = [p for p in held if age.get(id(p), 0) < cfg.hold]
        age = {id(p): age.get(id(p), 0) + 1 for p in held}
        out.append(poses)
        previous = poses + held
        tracked = [p.next_roi(model.config.roi_scale) for p in poses]
    return out


def observations(frames: np.ndarray, poses: list[list[Pose]]) -> list[list[Observation]]:
    H, W = frames.shape[1:3]
    obs = []
    for image, frame_poses in zip(frames, poses, strict=True):
        obs.append([
            Observation(p.box(), blazepose_to_coco(p.landmarks, p.score), appearance(image, p.mask(H, W), p.box()), p.score, p)
            for p in frame_poses
        ])  # fmt: skip
    return obs


def _moved_mask(mask: np.ndarray, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """``mask`` moved and scaled so that box ``src`` lands on box ``dst``."""
    s = (dst[2:] - dst[:2]) / np.maximum(src[2:] - src[:2], 1e-6)
    t = dst[:2] - s * src[:2]
    M = np.array([[s[0], 0, t[0] + 0.5 * s[0] - 0.5], [0, s[1], t[1] + 0.5 * s[1] - 0.5]])
    H, W = mask.shape
    return cv2.warpAffine(mask, M, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def assemble(tracks: list[Track], num_frames: int, height: int, width: int) -> Perception:
    """Arrays of the final tracks, interpolated inside each track's span."""
    F, P = num_frames, len(tracks)
    out = Perception(
        [t.id for t in tracks], np.zeros((F, P, 4)), np.zeros((F, P, 17, 3)),
        np.zeros((F, P, height, width), np.float32), np.zeros((F, P), bool),
        np.zeros((F, P, 33, 5)), np.zeros((F, P, 33, 3)), np.zeros((F, P)),
    )  # fmt: skip
    for f in range(F):  # instance masks: shared person masks split by nearest skeleton
        here = [p for p, t in enumerate(tracks) if f in t.frames]
        poses = [tracks[p].frames[f].ref for p in here]
        split = split_masks([q.landmarks for q in poses], [q.mask(height, width) for q in poses])
        for p, pose, mask in zip(here, poses, split, strict=True):
            out.masks[f, p] = mask
            out.landmarks[f, p], out.world_landmarks[f, p], out.scores[f, p] = pose.landmarks, pose.world, pose.score
    for p, track in enumerate(tracks):
        out.boxes[:, p], out.keypoints[:, p], out.observed[:, p] = interpolate(track, F)
        seen = sorted(track.frames)
        for f in range(F):
            if f not in track.frames and seen[0] < f < seen[-1]:
                near = min(seen, key=lambda s: abs(s - f))
                src = track.frames[near]
                out.masks[f, p] = _moved_mask(out.masks[near, p], src.box, out.boxes[f, p])
    return out


def perceive(frames: np.ndarray, people: int | None = None, assets_dir=None,
             config: PerceptionConfig | None = None, model: BlazePose | None = None) -> Perception:
    """Find, track and describe every person in ``frames`` ([F, H, W, 3] RGB uint8).

    ``people`` keeps the N most persistent tracks (None: every track that is not spurious).
    Raises ``MultiplyError("no_people_found")`` when nobody is found and ``missing_asset`` when
    the BlazePose models have not been fetched.
    """
    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise MultiplyError("invalid_input", f"perceive expects [F, H, W, 3] uint8 frames, got {frames.shape} {frames.dtype}")
    if people is not None and people < 1:
        raise MultiplyError("invalid_options", f"people must be at least 1, got {people}")
    cfg = config or PerceptionConfig()
    model = model or BlazePose(assets_dir, cfg.blazepose)
    poses = find_people(frames, model, cfg.track_rois, cfg.contact)
    tracks = track_people(observations(frames, poses), people, cfg.tracker)
    if not tracks:
        raise MultiplyError("no_people_found", f"no person was found in the {len(frames)} frames of the video")
    undo_flips(tracks, cfg.flips)
    return assemble(tracks, len(frames), frames.shape[1], frames.shape[2])
