"""Training schedules as data: a list of stages, each saying what is optimised and how hard.

A stage names the parameter groups it updates and may override loss weights; the trainer has
no epoch conditionals. Presets build the schedules used by ``multiply reconstruct``.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class LossWeights:
    """Weights of the loss terms (paper section 3.5; the official values are in the reference)."""

    rgb: float = 1.0
    mask: float = 0.5  # instance-mask L1 on rendered opacity (official 0.1, over far more steps)
    eikonal: float = 0.1
    opacity: float = 5e-3
    in_shape: float = 0.0
    temporal: float = 300.0  # squared second differences; as strong as in the body fit (swept on the hug)
    pose_prior: float = 1e-2
    translation_prior: float = 0.0  # squared m from the initial translation; 10 measured: 1p walk MPJPE 67->60 mm, 2p hug V-IoU 0.725->0.717
    shape_prior: float = 1e-1
    tv: float = 0.0  # tri-plane total variation
    keypoints: float = 0.5  # 2D keypoint reprojection (Geman-McClure), when keypoints are given
    depth_order: float = 0.1  # contact stages only
    interpenetration: float = 1.0  # contact stages only
    # Learned surfaces inside each other (rendering stages, several people; off with the other
    # inter-person terms, pipeline.training_schedule). Weight 10 measured on the raw-video hugs
    # and the ablation's row (c), docs/design.md, *Interpenetration of the learned surfaces*.
    overlap: float = 10.0

    def with_overrides(self, overrides: dict[str, float]) -> LossWeights:
        values = dict(self.__dict__)
        for key, value in overrides.items():
            if key not in values:
                raise KeyError(f"unknown loss weight {key!r}")
            values[key] = value
        return LossWeights(**values)


@dataclass
class Stage:
    """A phase of optimisation."""

    name: str
    steps: int
    fields: bool = True  # update the person fields, density and background
    poses: bool = False  # update per-frame pose and translation
    shape: bool = False  # update body shape
    alternate: bool = False  # confidence-guided: unreliable frames update poses only
    mode: str = "render"  # "render" (volume rendering) or "contact" (inter-person refinement)
    frames: int = 1  # frames per step of a contact stage (a render step always takes one)
    weights: dict[str, float] = field(default_factory=dict)  # loss weight overrides


@dataclass
class Schedule:
    """The ordered stages of one run."""

    stages: list[Stage]

    @property
    def total_steps(self) -> int:
        return sum(s.steps for s in self.stages)

    def locate(self, step: int) -> tuple[int, int]:
        """Global step -> (stage index, step within the stage)."""
        for i, stage in enumerate(self.stages):
            if step < stage.steps:
                return i, step
            step -= stage.steps
        return len(self.stages) - 1, self.stages[-1].steps


def default_schedule(steps: int) -> Schedule:
    """Field warm-up with fixed bodies (the in-shape prior on), then joint optimisation."""
    warm = max(1, steps // 6)
    return Schedule([
        Stage("warmup", warm, fields=True, poses=False, weights={"in_shape": 1e-1}),
        Stage("joint", steps - warm, fields=True, poses=True, shape=True),
    ])


def multiply_schedule(steps: int, contact_steps: int = 0, contact_frames: int = 1) -> Schedule:
    """The full method: warm-up, confidence-guided alternation, inter-person refinement, joint.

    Mirrors the official schedule in proportion: alternation until about half of training
    (official: epoch 500 of 1000+), a contact refinement at about a fifth and at the end of
    alternation (official: epochs 200 and 1000), then all frames jointly.
    """
    warm = max(1, steps // 6)
    alt = max(1, steps // 2 - warm)
    final = max(1, steps - warm - alt)
    stages = [Stage("warmup", warm, fields=True, poses=False, weights={"in_shape": 1e-1})]
    if contact_steps:
        half = alt // 3
        stages += [
            Stage("alternate", half, poses=True, shape=True, alternate=True),
            Stage("contact", contact_steps, fields=False, poses=True, mode="contact", frames=contact_frames),
            Stage("alternate2", alt - half, poses=True, shape=True, alternate=True),
            Stage("contact2", contact_steps, fields=False, poses=True, mode="contact", frames=contact_frames),
        ]
    else:
        stages.append(Stage("alternate", alt, poses=True, shape=True, alternate=True))
    stages.append(Stage("joint", final, poses=True, shape=True))
    return Schedule(stages)
