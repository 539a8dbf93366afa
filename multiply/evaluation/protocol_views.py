"""Image-space metrics of the evaluation protocol: the novel view and the segmentation.

The reconstruction drawn into the held-out novel camera and compared with its gt image in a
crop around both people (PSNR, SSIM, LPIPS; also on the whole frame, ``full_frame``, the
way published figures on black backgrounds are usually taken), and the run's instance masks (and its rasterised
mesh masks) scored against the gt masks. Split out of :mod:`multiply.evaluation.protocol`.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import torch

from multiply.evaluation.image import psnr, ssim
from multiply.evaluation.loaders import SceneRecord, load_cameras, read_image, read_mask
from multiply.evaluation.lpips import FETCH_COMMAND, LPIPS, LPIPSWeightsMissing
from multiply.evaluation.protocol_common import (
    IMAGE_METRICS,
    MIN_CROP,
    PSNR_CAP_DB,
    SEGMENTATION,
    _mean,
)
from multiply.evaluation.segmentation import mask_scores
from multiply.rendering.camera import Camera
from multiply.rendering.raster import interpolate, rasterize

# ----------------------------------------------------------------------------- images


def _render(pred: SceneRecord, frame: int, cam: Camera) -> tuple[np.ndarray, np.ndarray, bool]:
    """Predicted meshes drawn into ``cam`` with vertex colours: (rgb [H, W, 3], fg, had colours)."""
    verts, faces, colours, coloured = [], [], [], True
    for mesh in pred.meshes:
        if mesh is None or mesh.empty or not mesh.has(frame):
            continue
        verts.append(torch.from_numpy(np.asarray(mesh.at(frame), np.float32)))
        faces.append(torch.from_numpy(mesh.faces))
        c = mesh.colors_at(frame)
        if c is None:
            coloured = False
            colours.append(torch.full((mesh.vertices.shape[1], 3), 0.5))
        else:
            colours.append(torch.from_numpy(np.asarray(c[:, :3], np.float32) / 255.0))
    if not verts:
        return np.zeros((cam.height, cam.width, 3)), np.zeros((cam.height, cam.width), bool), True
    frags = rasterize(verts, faces, cam)
    rgb = interpolate(frags, verts, faces, cam, colours).clamp(0, 1).double().numpy()
    return rgb, frags.mask.numpy(), coloured


def _crop_box(fg: np.ndarray) -> tuple[slice, slice] | None:
    """Bounding box of ``fg`` grown to at least MIN_CROP px per side (inside the image)."""
    rows, cols = np.flatnonzero(fg.any(axis=1)), np.flatnonzero(fg.any(axis=0))
    if rows.size == 0:
        return None
    out = []
    for lo, hi, size in ((rows[0], rows[-1] + 1, fg.shape[0]), (cols[0], cols[-1] + 1, fg.shape[1])):
        need = min(MIN_CROP, size) - (hi - lo)
        if need > 0:
            lo = max(0, lo - need // 2 - need % 2)
            hi = min(size, lo + max(MIN_CROP, hi - lo))
            lo = max(0, hi - min(MIN_CROP, size)) if hi - lo < min(MIN_CROP, size) else lo
        out.append(slice(int(lo), int(hi)))
    return out[0], out[1]


def _novel_view(pred: SceneRecord, gt: SceneRecord, frames: list[int], notes: dict) -> dict:
    out: dict = {k: None for k in IMAGE_METRICS}
    out["full_frame"] = {k: None for k in IMAGE_METRICS}
    novel = gt.novel_dir
    if novel is None or not (novel / "cameras.json").is_file():
        for k in IMAGE_METRICS:
            notes[k] = f"no novel-view ground truth ({gt.root.parent / 'novel'}/cameras.json missing)"
        return out
    cams = load_cameras(novel / "cameras.json")
    try:
        model = LPIPS.load()
    except LPIPSWeightsMissing:
        model = None
        notes["lpips"] = f"LPIPS weights are missing: run `{FETCH_COMMAND}`"
    vals: dict[str, list] = {k: [] for k in IMAGE_METRICS}
    whole: dict[str, list] = {k: [] for k in IMAGE_METRICS}  # the same on the whole frame
    skipped, uncoloured = [], False
    for f in frames:
        gt_img = read_image(novel / "images" / f"{f:04d}.png")
        gt_ids = read_mask(novel / "masks" / f"{f:04d}.png")
        if gt_img is None or gt_ids is None or f >= len(cams):
            skipped.append(f)
            continue
        gt_fg = gt_ids > 0
        if pred.is_gt:
            src = pred.novel_dir
            p_img = read_image(src / "images" / f"{f:04d}.png") if src else None
            p_ids = read_mask(src / "masks" / f"{f:04d}.png") if src else None
            if p_img is None or p_ids is None or p_img.shape != gt_img.shape:
                skipped.append(f)
                continue
            p_fg = p_ids > 0
        else:
            p_img, p_fg, coloured = _render(pred, f, cams[f])
            uncoloured |= not coloured
            if p_img.shape != gt_img.shape:
                skipped.append(f)
                continue
        box = _crop_box(gt_fg | p_fg)
        if box is None:
            skipped.append(f)
            continue
        a_full = np.where(p_fg[..., None], p_img, 0.0)
        b_full = np.where(gt_fg[..., None], gt_img, 0.0)
        for into, a, b in ((vals, a_full[box], b_full[box]), (whole, a_full, b_full)):
            into["psnr"].append(min(psnr(a, b), PSNR_CAP_DB))
            if min(a.shape[:2]) >= 11:
                into["ssim"].append(ssim(a, b))
            if model is not None and min(a.shape[:2]) >= 32:
                into["lpips"].append(model.distance(a, b))
    for k in IMAGE_METRICS:
        out[k] = _mean(vals[k])
        if out[k] is None and k not in notes:
            notes[k] = "no novel-view frame could be compared (images, masks or crop too small)"
    out["full_frame"] = {k: _mean(whole[k]) for k in IMAGE_METRICS}
    if skipped and any(out[k] is not None for k in IMAGE_METRICS):
        notes["novel_view_frames_skipped"] = f"frames {skipped} had no novel image, mask or person"
    if uncoloured:
        notes["novel_view_colours"] = "a mesh had no vertex colours; drawn grey"
    return out


# ----------------------------------------------------------------------------- segmentation


def _segmentation(pred: SceneRecord, gt: SceneRecord, g: int, p: int | None, frames) -> tuple[dict, str | None]:
    scores: dict[str, list] = {k: [] for k in SEGMENTATION}
    if pred.masks_dir is None:
        return scores, "the reconstruction has no masks/ directory"
    missing = []
    for f in frames:
        gt_ids = gt.mask(f)
        if gt_ids is None:
            continue
        ids = pred.mask(f)
        if ids is None:
            missing.append(f)
            ids = np.zeros_like(gt_ids)
        if ids.shape != gt_ids.shape:
            ids = cv2.resize(ids, gt_ids.shape[::-1], interpolation=cv2.INTER_NEAREST)
        pm = ids == p + 1 if p is not None else np.zeros(gt_ids.shape, bool)
        s = mask_scores(pm, gt_ids == g + 1)
        for k in SEGMENTATION:
            scores[k].append(s[k.removeprefix("seg_")])
    if not scores["seg_iou"]:
        return scores, "no ground-truth masks for the evaluated frames"
    return scores, (f"predicted masks missing for frames {missing} (scored as empty)" if missing else None)


def _mesh_seg_iou(pred: SceneRecord, gt: SceneRecord, match, frames) -> float | None:
    """Mean IoU of the rasterised meshes' masks (``mesh_masks/``): what the geometry alone
    explains, beside ``seg_iou`` of the run's instance masks (the segmenter's, when it segments)."""
    if pred.mesh_masks_dir is None:
        return None
    meshes = dataclasses.replace(pred, masks_dir=pred.mesh_masks_dir)
    return _mean([s for g, p in enumerate(match) for s in _segmentation(meshes, gt, g, p, frames)[0]["seg_iou"]])
