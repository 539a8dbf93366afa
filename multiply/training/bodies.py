"""Learnable body parameters: one shape per person, pose and translation per frame and person.

Pose and translation are embeddings indexed by frame, so a step that renders frame ``f`` only
touches that frame's rows. The initial values are kept as buffers for the pose prior.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn

from multiply.body.base import BodyModel, BodyOutput, canonical_body
from multiply.body.rotations import invert_rigid


@dataclass
class BodyInit:
    """Initial body parameters (numpy or torch), frames first."""

    shape: Tensor  # [P, S]
    pose: Tensor  # [F, P, J, 3]
    translation: Tensor  # [F, P, 3]


def save_bodies(path: Path, init: BodyInit, **extra) -> None:
    """``init`` (CPU tensors) as ``shape``, ``pose``, ``translation`` in an ``.npz``, with
    ``extra`` arrays beside them."""
    np.savez(path, shape=init.shape.numpy(), pose=init.pose.numpy(), translation=init.translation.numpy(), **extra)


def load_bodies(path: Path) -> BodyInit:
    """The :class:`BodyInit` of a :func:`save_bodies` file."""
    saved = np.load(path)
    return BodyInit(*(torch.from_numpy(saved[k]) for k in ("shape", "pose", "translation")))


class BodyParams(nn.Module):
    """Per-frame body parameters of ``P`` people over ``F`` frames."""

    def __init__(self, body: BodyModel, init: BodyInit) -> None:
        super().__init__()
        self.body = body
        self.shape = nn.Parameter(init.shape.float().clone())
        self.pose = nn.Parameter(init.pose.float().clone())
        self.translation = nn.Parameter(init.translation.float().clone())
        self.register_buffer("init_shape", init.shape.float().clone())
        self.register_buffer("init_pose", init.pose.float().clone())
        self.register_buffer("init_translation", init.translation.float().clone())
        self._canonical: tuple[tuple, BodyOutput] | None = None  # (shape's key, body) when shape is frozen

    @property
    def frames(self) -> int:
        return self.pose.shape[0]

    @property
    def persons(self) -> int:
        return self.pose.shape[1]

    def posed(self, frame: int) -> BodyOutput:
        """The P bodies at one frame."""
        return self.body.forward(self.shape, self.pose[frame], self.translation[frame])

    def posed_all(self) -> BodyOutput:
        """All frames, flattened to a batch of F * P (frame-major)."""
        F, P = self.frames, self.persons
        shape = self.shape[None].expand(F, -1, -1).reshape(F * P, -1)
        return self.body.forward(shape, self.pose.reshape(F * P, -1, 3), self.translation.reshape(F * P, 3))

    def canonical(self) -> BodyOutput:
        """The P bodies in the canonical pose (depends on shape only).

        While the shape takes no gradient (the rendering stages after a body fit keep it) the
        result is computed once and reused until the shape's values change (an optimiser step,
        a loaded checkpoint or a move to another device gives it a new version or storage).
        """
        if self.shape.requires_grad and torch.is_grad_enabled():
            return canonical_body(self.body, self.shape)
        key = (self.shape.data_ptr(), self.shape._version, self.shape.device)
        if self._canonical is None or self._canonical[0] != key:
            with torch.no_grad():
                self._canonical = (key, canonical_body(self.body, self.shape))
        return self._canonical[1]

    def set_trainable(self, poses: bool, shape: bool) -> None:
        """Which parameters take gradients: per-frame pose and translation, and the shape.
        A frozen shape builds no autograd graph through the body model's shape blend."""
        self.pose.requires_grad_(poses)
        self.translation.requires_grad_(poses)
        self.shape.requires_grad_(shape)

    def canonical_to_posed_all(self, posed: BodyOutput | None = None) -> Tensor:
        """[F, P, J, 4, 4] transforms taking each person's canonical points to every frame.

        ``posed`` is :meth:`posed_all`'s output when the caller already has it.
        """
        posed = posed if posed is not None else self.posed_all()
        F, P = self.frames, self.persons
        rest_to_canonical = invert_rigid(self.canonical().transforms)  # [P, J, 4, 4]
        return posed.transforms.reshape(F, P, *posed.transforms.shape[1:]) @ rest_to_canonical
