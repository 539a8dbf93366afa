"""Where two people's masks meet: the boundary pixels re-decided by each person's colours.

Per-person segmentation (:func:`multiply.segmentation.segment_people`) leaves the line between
two touching people where the meshes put it: each person's prompt marks the other people's mesh
pixels as definite background, and overlaps go to the nearer mesh. Where the meshes are a pixel
off, so is that line, and at 256 px those pixels are a large share of the error: in the
ablation's row (c) (2-person hug) 5,471 of the final masks' person pixels over 32 frames sat in
the wrong person, against 1,776 when the meshes came from ground-truth masks
(docs/segmentation.md, *Where two people meet*).

:func:`refine_contact_lines` moves such a line by colour. For each pair of people whose masks touch,
the *contested* pixels are those of either mask within one pixel of the other; each person's
colour model is a k-nearest-neighbour density in CIELAB over a sample of their own pixels away
from that strip (their core). A contested pixel changes hands when the log density ratio,
smoothed over its 3 x 3 neighbourhood, favours the other person by more than ``margin``;
undecided pixels keep the meshes' answer. Each round can move the line by one pixel; the
colour models stay those of the first round, so the line cannot walk into a person whose
colours it has started to take. The boundary with the background is left alone (GrabCut and
the background plate decide that one).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from multiply.segmentation.base import as_uint8_rgb

__all__ = ["ContactLineConfig", "refine_contact_lines"]

_KERNEL = np.ones((3, 3), np.uint8)


@dataclass
class ContactLineConfig:
    """Colour re-decision of the pixels where two people's masks meet (``rounds = 0``: off)."""

    rounds: int = 3  # passes; each can move a boundary by one pixel
    margin: float = 0.3  # smoothed log colour-density ratio a pixel needs to change hands
    neighbours: int = 15  # k of the k-nearest-neighbour colour density
    samples: int = 800  # colour samples in each person's model
    min_core: int = 50  # a person with fewer core pixels keeps the meshes' boundary
    seed: int = 0


class _ColourModel:
    """k-nearest-neighbour colour density of one person's core pixels (CIELAB)."""

    def __init__(self, colours: np.ndarray, cfg: ContactLineConfig, rng: np.random.Generator) -> None:
        if len(colours) > cfg.samples:
            colours = colours[rng.choice(len(colours), cfg.samples, replace=False)]
        self.k = min(cfg.neighbours, len(colours))
        self.tree = cKDTree(colours)

    def log_density(self, colours: np.ndarray) -> np.ndarray:
        """Up to a constant: minus the log of (1 + mean distance to the k nearest samples)."""
        d, _ = self.tree.query(colours, k=self.k)
        d = d.reshape(len(colours), -1)
        return -np.log1p(d.mean(axis=1))


def _near(mask: np.ndarray) -> np.ndarray:
    """Pixels of ``mask`` and their 8-neighbours."""
    return cv2.dilate(mask.astype(np.uint8), _KERNEL) > 0


def refine_contact_lines(image: np.ndarray, masks: np.ndarray, cfg: ContactLineConfig | None = None) -> np.ndarray:
    """Disjoint masks ``[P, H, W]`` with the lines between touching people moved onto colour
    evidence (a new array; ``image`` ``[H, W, 3]`` RGB, uint8 or float in [0, 1]). See the module docstring."""
    cfg = cfg or ContactLineConfig()
    masks = np.asarray(masks, dtype=bool)
    P = masks.shape[0]
    if cfg.rounds <= 0 or P < 2:
        return masks.copy()
    if (masks.sum(axis=0) > 1).any():
        raise ValueError("refine_contact_lines needs disjoint masks (resolve_overlaps first)")
    image = as_uint8_rgb(image)
    if image.shape[:2] != masks.shape[1:]:
        raise ValueError(f"image is {image.shape[:2]}, masks are {masks.shape[1:]}")
    lab = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2LAB).astype(np.float32)
    rng = np.random.default_rng(cfg.seed)
    labels = np.where(masks.any(axis=0), masks.argmax(axis=0), -1)
    original = labels.copy()
    models: dict[tuple[int, int], tuple[_ColourModel, _ColourModel] | None] = {}
    for _ in range(cfg.rounds):
        start = labels.copy()
        near = [_near(start == p) for p in range(P)]
        for p in range(P):
            for q in range(p + 1, P):
                contested = ((start == p) & near[q]) | ((start == q) & near[p])
                if not contested.any():
                    continue
                if (p, q) not in models:
                    strip = _near(contested)
                    cores = [(original == r) & ~strip for r in (p, q)]
                    ok = all(c.sum() >= cfg.min_core for c in cores)
                    models[(p, q)] = tuple(_ColourModel(lab[c], cfg, rng) for c in cores) if ok else None
                pair = models[(p, q)]
                if pair is None:
                    continue
                x = lab[contested]
                ratio = np.zeros(labels.shape, np.float32)
                ratio[contested] = np.clip(pair[0].log_density(x) - pair[1].log_density(x), -10, 10)
                ratio = cv2.GaussianBlur(ratio, (3, 3), 0)[contested]
                labels[contested] = np.where(ratio > cfg.margin, p, np.where(ratio < -cfg.margin, q, start[contested]))
    return np.stack([labels == p for p in range(P)])
