"""The offline default segmenter: prompts turned into a GrabCut trimap, refined by ``cv2.grabCut``.

No learned weights of its own: it combines whatever the prompts say (the rendered mesh mask, a
learned person-mask prior such as BlazePose's, the box, positive/negative points and other
people's mesh pixels) into GrabCut's four labels and lets GrabCut's colour models (a Gaussian
mixture per side and a contrast-sensitive smoothness term) move the boundary onto image edges.

Trimap, built in a crop around the prompts (the prompt region plus a margin, downscaled to at
most ``max_side`` pixels for speed):

* definite background: outside the *allowed* region (the box grown by ``box_margin``, the mask
  prompt and the prior grown by a ``ring``), on ``exclude`` pixels and on negative-point discs;
* definite foreground: positive-point discs;
* definite foreground also where the prior exceeds ``prior_definite``;
* probable foreground: the mask prompt eroded by ``erode`` and pixels where the prior exceeds
  ``prior_threshold``; with neither, the box interior (what ``GC_INIT_WITH_RECT`` would do);
* probable background: the rest of the allowed region (the ring around the mask prompt);
* with a static camera's background plate (``Prompts.plate_diff``), undecided pixels far from
  the plate become definite foreground and those matching it definite background.

Later writers win: positive discs, then negative discs, then ``exclude``. The hard constraints
are applied once more to the full-resolution output. With only points, the region is their box
grown by ``points_margin``. Without any prompt the result is empty with score 0.

Score: IoU of the output with the mask prompt; without one, with the prior (``> 0.5``); without
either, the IoU of the output's box with the prompt box (a person fills their box tightly);
with points only, the fraction of points on the right side of the output. When GrabCut cannot
run (too few samples on one side), or collapses (IoU with the mask prompt below
``min_agreement``), the trimap's foreground is returned (in the collapse case scored with that
low IoU, so callers see the disagreement).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from multiply.segmentation.base import (
    Prompts,
    Segmentation,
    as_uint8_rgb,
    box_iou,
    mask_box,
    mask_iou,
)

__all__ = ["PromptedConfig", "PromptedSegmenter"]

Box = tuple[float, float, float, float]


@dataclass
class PromptedConfig:
    """Settings of :class:`PromptedSegmenter` (lengths as fractions are of the prompt region's
    diagonal unless said otherwise)."""

    iterations: int = 3
    """GrabCut iterations (each re-fits both colour models and re-solves the graph cut)."""
    crop_margin: float = 0.25
    """Crop = prompt region grown on each side by this fraction of its longer side."""
    min_margin_px: int = 8
    """Lower bound, in pixels, of the crop margin and of the box margin."""
    box_margin: float = 0.05
    """Pixels farther outside the box than this fraction of its longer side are definite
    background (unless the grown mask prompt or prior reaches them)."""
    ring: float = 0.10
    """Width of the probable-background ring around the mask prompt and the prior."""
    erode: float = 0.02
    """Erosion of the mask prompt before it becomes probable foreground."""
    core: float = 0.0
    """Erosion of the mask prompt whose remainder is DEFINITE foreground (0: none). A core
    keeps GrabCut from wiping a person whose colours resemble the background."""
    point_radius: float = 0.015
    """Radius of the definite-foreground/background discs drawn at point prompts."""
    min_point_radius_px: float = 2.0
    """Lower bound of the disc radius, in full-resolution pixels."""
    exclude_keeps_own: bool = False
    """Leave pixels of ``exclude`` that the own mask prompt also covers to GrabCut."""
    prior_threshold: float = 0.5
    """Prior values above this are probable foreground."""
    prior_definite: float | None = 0.8
    """Prior values above this are DEFINITE foreground (None: never). A confident learned prior
    is more reliable than GrabCut's colour models where clothing resembles the background; on
    the hug ablation (BlazePose prior) initial-mask IoU 0.659 (None) -> 0.683 (0.8);
    0.7 gave 0.693 but over-grows a shifted, blurred prior (tests/segmentation)."""
    plate_fg: float | None = 40.0
    """Where the trimap is undecided (probable fore- or background), pixels differing from the
    static background plate (``Prompts.plate_diff``) by more than this are DEFINITE foreground
    (None: never). On the hug, prompted by an engine run's meshes: per-person IoU 0.859 -> 0.919
    with 40 / 10 (25 / 8: 0.899, 60 / 15: 0.919, 50 / 12: 0.919)."""
    plate_bg: float | None = 10.0
    """... and pixels within this of the plate are DEFINITE background (None: never)."""
    points_margin: float = 0.5
    """With points only: their box is grown by this fraction of its size (at least
    ``points_min_grow`` of the image's shorter side) and used as the box (a weak fallback)."""
    points_min_grow: float = 0.25
    """See ``points_margin``."""
    max_side: int | None = 320
    """GrabCut runs on the crop downscaled so its longer side is at most this (None: full res)."""
    min_samples: int = 16
    """GrabCut needs at least this many pixels on each side; otherwise the trimap is returned."""
    min_agreement: float = 0.2
    """Collapse guard: when GrabCut's result has IoU below this with the mask prompt (e.g. the
    background colour model swallowed the person because ``exclude`` shares their colours), the
    trimap's foreground is returned instead, scored with that low IoU."""
    seed: int = 0
    """Seed of OpenCV's RNG (GrabCut's k-means initialisation), for repeatable results."""


def _disc_mask(shape: tuple[int, int], points: np.ndarray, radius: float) -> np.ndarray:
    """Bool mask of filled discs of ``radius`` pixels centred on ``(x, y)`` points."""
    out = np.zeros(shape, dtype=np.uint8)
    r = max(1, int(round(radius)))
    for x, y in points:
        if np.isfinite(x) and np.isfinite(y):
            cv2.circle(out, (int(np.floor(x)), int(np.floor(y))), r, 1, thickness=-1)
    return out.astype(bool)


def _morph(mask: np.ndarray, radius: float, dilate: bool) -> np.ndarray:
    r = int(round(radius))
    if r <= 0:
        return mask.copy()
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    op = cv2.dilate if dilate else cv2.erode
    return op(mask.astype(np.uint8), kernel).astype(bool)


def _union_box(boxes: list[Box | None]) -> Box | None:
    boxes = [b for b in boxes if b is not None]
    if not boxes:
        return None
    arr = np.asarray(boxes, dtype=np.float64)
    return (
        float(arr[:, 0].min()),
        float(arr[:, 1].min()),
        float(arr[:, 2].max()),
        float(arr[:, 3].max()),
    )


class PromptedSegmenter:
    """GrabCut refinement of mesh-mask, prior, box and point prompts (see the module docstring)."""

    name = "prompted"

    def __init__(self, config: PromptedConfig | None = None) -> None:
        self.config = config or PromptedConfig()

    # -- prompt geometry ------------------------------------------------------------------
    def _effective_box(self, prompts: Prompts, h: int, w: int) -> Box | None:
        """The prompt box, or (points only) a box grown around the positive points."""
        if prompts.box is not None:
            return prompts.box
        has_map = (prompts.mask is not None and prompts.mask.any()) or (
            prompts.prior is not None and (prompts.prior > self.config.prior_threshold).any()
        )
        if has_map or len(prompts.positive) == 0:
            return None
        (x0, y0), (x1, y1) = prompts.positive.min(0), prompts.positive.max(0)
        grow = max(
            self.config.points_margin * max(x1 - x0, y1 - y0),
            self.config.points_min_grow * min(h, w),
        )
        return x0 - grow, y0 - grow, x1 + grow, y1 + grow

    def _region(self, prompts: Prompts, box: Box | None) -> Box | None:
        prior_box = None
        if prompts.prior is not None:
            prior_box = mask_box(prompts.prior > self.config.prior_threshold)
        mask_b = mask_box(prompts.mask) if prompts.mask is not None else None
        return _union_box([box, mask_b, prior_box])

    def _crop(self, region: Box, h: int, w: int) -> tuple[int, int, int, int]:
        size = max(region[2] - region[0], region[3] - region[1])
        m = max(self.config.min_margin_px, self.config.crop_margin * size)
        x0 = int(np.clip(np.floor(region[0] - m), 0, w))
        y0 = int(np.clip(np.floor(region[1] - m), 0, h))
        x1 = int(np.clip(np.ceil(region[2] + m), 0, w))
        y1 = int(np.clip(np.ceil(region[3] + m), 0, h))
        return x0, y0, x1, y1

    # -- trimap ---------------------------------------------------------------------------
    def _trimap(
        self,
        prompts: Prompts,
        box: Box | None,
        crop: tuple[int, int, int, int],
        scale: float,
        shape: tuple[int, int],
        diag: float,
    ) -> np.ndarray:
        """GrabCut labels in the work frame (the crop, scaled by ``scale``, of size ``shape``)."""
        cfg = self.config
        cx0, cy0, cx1, cy1 = crop

        def to_work(m: np.ndarray) -> np.ndarray:
            sub = m[cy0:cy1, cx0:cx1].astype(np.float32)
            return cv2.resize(sub, (shape[1], shape[0]), interpolation=cv2.INTER_AREA) > 0.5

        def pts(p: np.ndarray) -> np.ndarray:
            return (p - np.array([cx0, cy0])) * scale

        allowed = np.zeros(shape, dtype=bool)
        seed = np.zeros(shape, dtype=bool)
        ring, erode = cfg.ring * diag * scale, cfg.erode * diag * scale
        maps = []
        if prompts.mask is not None and prompts.mask.any():
            maps.append(("mask", to_work(prompts.mask)))
        if prompts.prior is not None:
            maps.append(("prior", to_work(prompts.prior > cfg.prior_threshold)))
        for kind, m in maps:
            allowed |= _morph(m, ring, dilate=True)
            seed |= _morph(m, max(erode, 1.0), dilate=False) if kind == "mask" else m
        if box is not None:
            grow = max(cfg.min_margin_px, cfg.box_margin * max(box[2] - box[0], box[3] - box[1]))
            bx = (np.array(box) - np.array([cx0, cy0, cx0, cy0])) * scale
            g = grow * scale
            ys, xs = np.mgrid[0 : shape[0], 0 : shape[1]] + 0.5
            allowed |= (xs >= bx[0] - g) & (xs < bx[2] + g) & (ys >= bx[1] - g) & (ys < bx[3] + g)
            if not maps:
                seed |= (xs >= bx[0]) & (xs < bx[2]) & (ys >= bx[1]) & (ys < bx[3])
        labels = np.where(allowed, cv2.GC_PR_BGD, cv2.GC_BGD).astype(np.uint8)
        labels[seed & allowed] = cv2.GC_PR_FGD
        radius = max(cfg.point_radius * diag, cfg.min_point_radius_px) * scale
        labels[_disc_mask(shape, pts(prompts.positive), radius)] = cv2.GC_FGD
        labels[_disc_mask(shape, pts(prompts.negative), radius)] = cv2.GC_BGD
        if prompts.prior is not None and cfg.prior_definite is not None:
            labels[to_work(prompts.prior > cfg.prior_definite) & allowed] = cv2.GC_FGD
        own = None
        if prompts.mask is not None and prompts.mask.any():
            own = to_work(prompts.mask)
            if cfg.core > 0:
                core = _morph(own, cfg.core * diag * scale, dilate=False)
                labels[core & allowed] = cv2.GC_FGD
        if prompts.exclude is not None:
            # Other people's mesh pixels are background, except where this person's own mesh
            # is there too: those overlaps are decided by depth order afterwards.
            ex = to_work(prompts.exclude)
            if own is not None and cfg.exclude_keeps_own:
                ex &= ~own
            labels[ex] = cv2.GC_BGD
        if prompts.plate_diff is not None:
            # Only undecided pixels: hard prompts (points, exclude, core, outside) stay as they are.
            undecided = (labels == cv2.GC_PR_FGD) | (labels == cv2.GC_PR_BGD)
            diff = np.nan_to_num(prompts.plate_diff, nan=-1.0)  # unknown plate: neither
            if cfg.plate_fg is not None:
                labels[undecided & to_work(diff > cfg.plate_fg)] = cv2.GC_FGD
            if cfg.plate_bg is not None:
                labels[undecided & to_work((diff >= 0) & (diff < cfg.plate_bg))] = cv2.GC_BGD
        return labels

    def _grabcut(self, image: np.ndarray, labels: np.ndarray) -> np.ndarray:
        fg_init = _trimap_fg(labels)
        n_fg = int(np.count_nonzero(fg_init))
        if n_fg < self.config.min_samples or labels.size - n_fg < self.config.min_samples:
            return fg_init
        work = labels.copy()
        bgd = np.zeros((1, 65), np.float64)
        fgd = np.zeros((1, 65), np.float64)
        cv2.setRNGSeed(self.config.seed)
        try:
            cv2.grabCut(image, work, None, bgd, fgd, self.config.iterations, cv2.GC_INIT_WITH_MASK)
        except cv2.error:
            return fg_init
        return (work == cv2.GC_FGD) | (work == cv2.GC_PR_FGD)

    # -- public ---------------------------------------------------------------------------
    def segment(
        self, image: np.ndarray, prompts: Prompts, key: object | None = None
    ) -> Segmentation:
        """Segment one person; ``key`` is unused (no per-frame state)."""
        img = as_uint8_rgb(image)
        h, w = img.shape[:2]
        prompts.check(h, w)
        box = self._effective_box(prompts, h, w)
        region = self._region(prompts, box)
        out = np.zeros((h, w), dtype=bool)
        if region is None:
            return Segmentation(out, 0.0)
        crop = self._crop(region, h, w)
        cx0, cy0, cx1, cy1 = crop
        if cx1 - cx0 < 2 or cy1 - cy0 < 2:
            return Segmentation(out, 0.0)
        longest = max(cx1 - cx0, cy1 - cy0)
        scale = 1.0 if not self.config.max_side else min(1.0, self.config.max_side / longest)
        shape = (max(2, int(round((cy1 - cy0) * scale))), max(2, int(round((cx1 - cx0) * scale))))
        scale_xy = shape[1] / (cx1 - cx0)  # exact horizontal factor after rounding
        diag = float(np.hypot(region[2] - region[0], region[3] - region[1]))
        sub = img[cy0:cy1, cx0:cx1]
        if shape != sub.shape[:2]:
            sub = cv2.resize(sub, (shape[1], shape[0]), interpolation=cv2.INTER_AREA)
        labels = self._trimap(prompts, box, crop, scale_xy, shape, diag)
        fg = self._upscale(self._grabcut(np.ascontiguousarray(sub), labels), (cy1 - cy0, cx1 - cx0))
        out[cy0:cy1, cx0:cx1] = fg
        self._enforce(out, prompts, diag)
        score = self._score(out, prompts, box)
        if prompts.mask is not None and prompts.mask.any() and score < self.config.min_agreement:
            out[:] = False
            out[cy0:cy1, cx0:cx1] = self._upscale(_trimap_fg(labels), (cy1 - cy0, cx1 - cx0))
            self._enforce(out, prompts, diag)
        return Segmentation(out, score)

    @staticmethod
    def _upscale(fg: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
        if fg.shape == shape:
            return fg
        return (
            cv2.resize(fg.astype(np.float32), (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR)
            > 0.5
        )

    def _enforce(self, out: np.ndarray, prompts: Prompts, diag: float) -> None:
        """Re-apply the hard constraints at full resolution (in place)."""
        radius = max(self.config.point_radius * diag, self.config.min_point_radius_px)
        if len(prompts.positive):
            out |= _disc_mask(out.shape, prompts.positive, radius)
        if len(prompts.negative):
            out &= ~_disc_mask(out.shape, prompts.negative, radius)
        if prompts.exclude is not None:
            out &= ~prompts.exclude

    def _score(self, out: np.ndarray, prompts: Prompts, box: Box | None) -> float:
        if prompts.mask is not None and prompts.mask.any():
            return mask_iou(out, prompts.mask)
        if prompts.prior is not None and (prompts.prior > self.config.prior_threshold).any():
            return mask_iou(out, prompts.prior > self.config.prior_threshold)
        if prompts.box is not None:
            return box_iou(mask_box(out), prompts.box)
        return _point_agreement(out, prompts)


def _trimap_fg(labels: np.ndarray) -> np.ndarray:
    return (labels == cv2.GC_FGD) | (labels == cv2.GC_PR_FGD)


def _point_agreement(out: np.ndarray, prompts: Prompts) -> float:
    """Fraction of point prompts on the right side of ``out`` (points outside the image count
    as wrong for positives and right for negatives)."""
    h, w = out.shape

    def inside(p: np.ndarray) -> np.ndarray:
        if len(p) == 0:
            return np.zeros(0, dtype=bool)
        j, i = np.floor(p[:, 0]).astype(int), np.floor(p[:, 1]).astype(int)
        ok = (i >= 0) & (i < h) & (j >= 0) & (j < w)
        res = np.zeros(len(p), dtype=bool)
        res[ok] = out[i[ok], j[ok]]
        return res

    pos, neg = inside(prompts.positive), inside(prompts.negative)
    total = len(pos) + len(neg)
    return float((pos.sum() + (~neg).sum()) / total) if total else 0.0
