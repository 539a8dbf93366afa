"""A background plate for a static camera: what each pixel shows when no person covers it.

With a fixed camera the backdrop stays put while people move, so most pixels are seen
uncovered in some frames. The plate is the per-pixel median of the frames where the pixel lies
outside every person's current mask grown by ``exclude_px`` (the masks are the prompts'
rendered meshes, never the ground truth). A frame's difference from the plate is then strong
evidence the segmenter lacks: a pixel far from the plate is a person (whatever its colour
resembles), one that matches it is background. :class:`~multiply.segmentation.prompted.PromptedSegmenter`
turns large differences into definite foreground and small ones into definite background
where its trimap was undecided (``PromptedConfig.plate_fg`` / ``plate_bg``).

Measured offline on the 2-person hug (prompts from an engine run's meshes, every other frame):
per-person IoU against the ground truth 0.859 without the plate, 0.919 with it; the error it
removes is person pixels GrabCut had called background (10 % of the union -> 2 %).

The plate is only used where it can be trusted: cameras that move between frames get none
(:func:`cameras_static`), a pixel needs ``min_frames`` uncovered frames, and a frame whose
uncovered pixels differ from the plate by more than ``max_residual`` (median; a moving
handheld camera, a lighting change) gets no plate cue.

Two things differ from the plate without being a person, and the cue (:meth:`BackgroundPlate.cue`)
discounts both. A pixel that varies by itself while uncovered (leaves moving in the wind,
flicker) has its difference reduced by ``spread_k`` times its own median deviation over the
uncovered frames. A pixel that looks like the plate in shadow (darker by a factor within
``shadow_ratio``, same chromaticity within ``shadow_chroma``: the brightness / chromaticity
distortion test of Horprasert et al., 1999) carries no cue at all: people's cast shadows move
with them, and as definite foreground they had become part of the person (on the real
courtyard clip the man's mask took his shadow and the tree behind him).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import cv2
import numpy as np
import torch

__all__ = ["PlateConfig", "BackgroundPlate", "cameras_static"]


@dataclass
class PlateConfig:
    """How the plate is estimated and when it is trusted (colour distances on 0-255)."""

    enabled: bool = True
    exclude_px: int = 4  # people's masks are grown by this before a pixel counts as uncovered
    # Pixels that no frame uncovers by ``exclude_px`` (next to people who hardly move) take their
    # plate from the frames that uncover them by these smaller margins, tried in order. Off by
    # default: (2, 1) lifted the raw 3-person hug's seg IoU 0.852 -> 0.877 but lowered the
    # 2-person hug's (row (c) 0.902 -> 0.893 / 0.906 -> 0.886 on seeds 0 / 1; raw 0.828 -> 0.822),
    # docs/segmentation.md, *Background plate*.
    fallback_px: tuple[int, ...] = ()
    min_frames: int = 3  # uncovered frames a pixel needs to have a plate value
    max_residual: float = 8.0  # frames whose uncovered pixels differ more (median) get no cue
    spread_k: float = 2.0  # the cue is the difference minus this times the pixel's own spread (0: off)
    shadow: bool = True  # pixels that look like the plate in shadow carry no cue
    shadow_ratio: tuple[float, float] = (0.25, 0.92)  # a shadow's brightness relative to the plate
    shadow_chroma: float = 0.12  # largest chromaticity distortion of a shadow (relative to its brightness)


@dataclass
class BackgroundPlate:
    """Per-pixel background colour and where it is known."""

    image: np.ndarray  # [H, W, 3] float32, 0-255 (0 where unknown)
    known: np.ndarray  # [H, W] bool
    config: PlateConfig
    spread: np.ndarray  # [H, W] float32: median max-channel deviation from the plate while uncovered (0 where unknown)

    @classmethod
    def estimate(cls, images: np.ndarray, people: np.ndarray, config: PlateConfig | None = None) -> BackgroundPlate:
        """Plate from ``images`` [F, H, W, 3] uint8 and the union of people's masks [F, H, W] bool."""
        cfg = config or PlateConfig()
        free = np.stack([_uncovered(m, cfg.exclude_px) for m in people])
        known = free.sum(0) >= cfg.min_frames
        for px in cfg.fallback_px:  # each tier fills only what the wider margins left unknown
            tier = np.stack([_uncovered(m, px) for m in people])
            fill = ~known & (tier.sum(0) >= cfg.min_frames)
            free[:, fill] = tier[:, fill]
            known |= fill
        stack = np.where(free[..., None], images.astype(np.float32), np.nan)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns: unknown pixels
            plate = np.where(known[..., None], np.nan_to_num(np.nanmedian(stack, axis=0)), 0.0).astype(np.float32)
            spread = np.nanmedian(np.abs(stack - plate).max(-1), axis=0)
        spread = np.where(known, np.nan_to_num(spread), 0.0).astype(np.float32)
        return cls(plate, known, cfg, spread)

    def difference(self, image: np.ndarray) -> np.ndarray:
        """[H, W] float32: max-over-channels |image - plate|, NaN where the plate is unknown."""
        diff = np.abs(image.astype(np.float32) - self.image).max(-1)
        return np.where(self.known, diff, np.nan).astype(np.float32)

    def residual(self, image: np.ndarray, people: np.ndarray, diff: np.ndarray | None = None) -> float:
        """Median difference over this frame's known pixels outside the grown ``people`` mask
        (``diff``: this frame's :meth:`difference`, when already computed)."""
        free = _uncovered(people, self.config.exclude_px) & self.known
        if not free.any():
            return float("inf")
        diff = self.difference(image) if diff is None else diff
        return float(np.median(diff[free]))

    def shadowed(self, image: np.ndarray) -> np.ndarray:
        """[H, W] bool: known pixels whose colour is the plate's, darkened as by a shadow."""
        cfg = self.config
        img, plate = image.astype(np.float32), self.image
        norm2 = (plate * plate).sum(-1)
        ratio = (img * plate).sum(-1) / np.maximum(norm2, 1e-6)  # brightness distortion
        chroma = np.linalg.norm(img - ratio[..., None] * plate, axis=-1) / np.maximum(ratio * np.sqrt(norm2), 1e-6)
        lo, hi = cfg.shadow_ratio
        return self.known & (norm2 > 1.0) & (ratio > lo) & (ratio < hi) & (chroma < cfg.shadow_chroma)

    def cue(self, image: np.ndarray, people: np.ndarray) -> np.ndarray | None:
        """The segmenter's plate prompt for this frame (:attr:`Prompts.plate_diff`): the
        difference less the pixel's own spread, NaN where the plate is unknown or the pixel looks
        like a shadow; None when this frame disagrees with the plate as a whole."""
        cfg = self.config
        diff = self.difference(image)
        if self.residual(image, people, diff) > cfg.max_residual:
            return None
        if cfg.spread_k > 0:
            diff = np.maximum(diff - cfg.spread_k * self.spread, 0.0)
        if cfg.shadow:
            diff = np.where(self.shadowed(image), np.nan, diff)
        return diff.astype(np.float32)


def _uncovered(people: np.ndarray, grow_px: int) -> np.ndarray:
    """[H, W] bool: pixels outside the ``people`` mask grown by ``grow_px`` (a square kernel)."""
    k = 2 * grow_px + 1
    return ~cv2.dilate(people.astype(np.uint8), np.ones((k, k), np.uint8)).astype(bool)


def cameras_static(K: torch.Tensor, R: torch.Tensor, t: torch.Tensor, atol: float = 1e-6) -> bool:
    """Whether every frame's camera ([F, 3, 3], [F, 3, 3], [F, 3]) equals the first one."""
    return all(torch.allclose(x, x[:1].expand_as(x), atol=atol) for x in (K, R, t))
