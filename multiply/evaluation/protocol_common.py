"""Constants and small helpers shared by the evaluation protocol's modules.

The protocol is split by concern (:mod:`multiply.evaluation.protocol` orchestrates;
``protocol_geometry``, ``protocol_bodies`` and ``protocol_views`` score). The sample counts,
thresholds and metric names they all read live here, in one place, so that no module imports the
orchestrator; :mod:`multiply.evaluation.protocol` imports the ones it uses.
"""

from __future__ import annotations

import math

import numpy as np

# Sample counts and resolutions of the default run (see docs/evaluation.md, "Protocol").
CHAMFER_SAMPLES = 30_000  # surface samples per mesh for Chamfer and normal consistency
P2S_SAMPLES = 5_000  # pred samples for P2S (exact point-to-triangle distances: the costly part)
P2S_MAX_EDGE = 0.02  # m; gt faces are split to this edge length to speed up P2S (same surface)
VIOU_PITCH = 0.02  # m, voxel edge of V-IoU
CONTACT_THRESHOLD = 0.02  # m, gt surface-vertex pairs of two people closer than this touch
# Where contact is detected. "clothed": between the gt clothed meshes, each touching clothed
# vertex then standing for its nearest naked-body vertex (if within CONTACT_BODY_RADIUS: loose
# parts such as a skirt's hem or a ponytail stand for none); "naked": between the gt naked
# bodies themselves. Garments keep the naked bodies of two people who hug in ``multiply synth``
# scenes more than 2 cm apart, so "naked" finds no contact there.
CONTACT_SURFACE = "clothed"
CONTACT_BODY_RADIUS = 0.03  # m, the thickest garment layer a contact vertex may lie on
MAX_CONTACT_PAIRS = 2000  # per frame and pair of people (random subsample, fixed seed)
PCDR_THRESHOLD = 0.15  # m
PSNR_CAP_DB = 100.0  # PSNR of identical crops (inf) is reported as this cap
MIN_CROP = 32  # px, novel-view crops are grown to at least this (LPIPS-Alex needs 32 x 32)

# Metric names each concern fills in (the scene / person / aligned tuples are in protocol.py).
GEOMETRY = ("v_iou", "chamfer_cm", "p2s_cm", "nc")
SEGMENTATION = ("seg_iou", "seg_precision", "seg_recall", "seg_f1")
IMAGE_METRICS = ("psnr", "ssim", "lpips")
COCO_HIPS = (11, 12)


def _mean(values) -> float | None:
    """Mean of the finite values, None when there is none."""
    arr = np.asarray([v for v in values if v is not None], dtype=np.float64)
    arr = arr[np.isfinite(arr)]
    return float(arr.mean()) if arr.size else None


def _finite(x: float) -> float | None:
    return float(x) if x is not None and math.isfinite(x) else None


def _transform(points: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Points [..., 3] through the 4x4 rigid transform ``M``, in float64."""
    return np.asarray(points, np.float64) @ M[:3, :3].T + M[:3, 3]
