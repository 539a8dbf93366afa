"""The promptable-segmentation contract: prompts in, one instance mask and a confidence out.

A :class:`Segmenter` turns an RGB frame plus the :class:`Prompts` for *one* person into a
:class:`Segmentation`. The prompts follow MultiPly's progressive prompting (paper sec. 3.3):
the rendered instance mask of the person's current mesh, its box, positive points (projected
body joints inside the mask) and negative points (other people's joints outside it). Two extras
that a SAM model cannot take directly but a classical backend can: ``exclude`` (other people's
mesh pixels, definite background) and ``prior`` (a learned person-mask probability map).

Conventions: images are ``[H, W, 3]`` uint8 RGB; masks ``[H, W]`` bool with row = image y,
column = image x; points and boxes are continuous pixel coordinates ``(x, y)``: the pixel
``mask[i, j]`` covers ``x in [j, j+1)``, ``y in [i, i+1)`` (its centre is ``(j+0.5, i+0.5)``).
Everything is numpy; no torch needed.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

__all__ = [
    "Prompts",
    "Segmentation",
    "Segmenter",
    "as_uint8_rgb",
    "mask_box",
    "box_iou",
    "mask_iou",
]


def _points(value: object) -> np.ndarray:
    """``[N, 2]`` float64 points; rows with a non-finite coordinate are dropped."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.size == 0:
        return np.zeros((0, 2), dtype=np.float64)
    arr = arr.reshape(-1, 2)
    return arr[np.isfinite(arr).all(axis=1)]


@dataclass
class Prompts:
    """Everything known about one person in one frame. Every field is optional."""

    mask: np.ndarray | None = None
    """``[H, W]`` bool: the rendered instance mask of this person's mesh (the mesh-mask prompt)."""
    box: tuple[float, float, float, float] | None = None
    """``(x0, y0, x1, y1)`` in pixels: the person's box (e.g. the mask's box plus 3%)."""
    positive: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    """``[N, 2]`` ``(x, y)`` pixel points on this person (projected joints inside the mask);
    rows with NaN/inf are dropped."""
    negative: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    """``[M, 2]`` ``(x, y)`` pixel points *not* on this person (other people's joints, background)."""
    exclude: np.ndarray | None = None
    """``[H, W]`` bool: other people's mesh pixels, treated as definite background."""
    prior: np.ndarray | None = None
    """``[H, W]`` float in ``[0, 1]``: a learned person-mask prior (e.g. BlazePose's mask)."""
    plate_diff: np.ndarray | None = None
    """``[H, W]`` float: colour distance (0-255) of the image from a static camera's background
    plate (:meth:`multiply.segmentation.plate.BackgroundPlate.cue`: less the pixel's own spread),
    NaN where it says nothing (plate unknown, or the pixel looks like a cast shadow)."""

    def __post_init__(self) -> None:
        self.positive = _points(self.positive)
        self.negative = _points(self.negative)
        if self.mask is not None:
            self.mask = np.asarray(self.mask).astype(bool)
        if self.exclude is not None:
            self.exclude = np.asarray(self.exclude).astype(bool)
        if self.prior is not None:
            self.prior = np.asarray(self.prior, dtype=np.float32)
        if self.plate_diff is not None:
            self.plate_diff = np.asarray(self.plate_diff, dtype=np.float32)
        if self.box is not None:
            x0, y0, x1, y1 = (float(v) for v in self.box)
            self.box = (min(x0, x1), min(y0, y1), max(x0, x1), max(y0, y1))

    def check(self, height: int, width: int) -> None:
        """Raise ``ValueError`` when a map prompt does not have the image's ``[H, W]`` shape."""
        for name in ("mask", "exclude", "prior", "plate_diff"):
            value = getattr(self, name)
            if value is not None and value.shape != (height, width):
                raise ValueError(
                    f"prompt {name} has shape {value.shape}, image is {(height, width)}"
                )

    def is_empty(self) -> bool:
        """True when there is nothing that says where the person is."""
        no_mask = self.mask is None or not self.mask.any()
        no_prior = self.prior is None or not (self.prior > 0.5).any()
        return no_mask and no_prior and self.box is None and len(self.positive) == 0


@dataclass
class Segmentation:
    """One person's mask in one frame."""

    mask: np.ndarray
    """``[H, W]`` bool."""
    score: float
    """The backend's confidence in ``[0, 1]`` (see each backend for what it measures)."""


@runtime_checkable
class Segmenter(Protocol):
    """A promptable segmenter. ``key`` identifies the frame so per-frame work can be cached."""

    name: str

    def segment(
        self, image: np.ndarray, prompts: Prompts, key: object | None = None
    ) -> Segmentation: ...


def as_uint8_rgb(image: np.ndarray) -> np.ndarray:
    """Validate an ``[H, W, 3]`` image; float images in ``[0, 1]`` are converted to uint8."""
    arr = np.asarray(image)
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise ValueError(f"expected an [H, W, 3] RGB image, got shape {arr.shape}")
    if arr.dtype != np.uint8:
        if np.issubdtype(arr.dtype, np.floating):
            arr = np.clip(np.rint(arr * 255.0), 0, 255)
        arr = arr.astype(np.uint8)
    return np.ascontiguousarray(arr)


def mask_box(mask: np.ndarray) -> tuple[float, float, float, float] | None:
    """The pixel box ``(x0, y0, x1, y1)`` enclosing a bool mask (``x1``/``y1`` exclusive)."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return None
    return float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1)


def box_iou(a: tuple[float, ...] | None, b: tuple[float, ...] | None) -> float:
    """IoU of two ``(x0, y0, x1, y1)`` boxes (0.0 when either is missing or empty)."""
    if a is None or b is None:
        return 0.0
    iw = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    ih = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = iw * ih
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return float(inter / union) if union > 0 else 0.0


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    """IoU of two bool masks; 1.0 when both are empty."""
    union = np.count_nonzero(a | b)
    if union == 0:
        return 1.0
    return float(np.count_nonzero(a & b) / union)
