"""The evaluation protocol behind ``multiply evaluate OUT GT_DIR``.

:func:`evaluate` reads a reconstruction (or a ground truth standing in for one) and a synthetic
ground truth, picks ``max_frames`` evenly spaced frames present in both, matches people, and
computes every metric of :mod:`multiply.evaluation` per person and frame. The full protocol
(sample counts, matching, crops, what a null means) is in ``docs/evaluation.md``, section
*Protocol*.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import sys
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np
import torch
import trimesh
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from multiply.evaluation.geometry import (
    align_centroid,
    chamfer_cm,
    intersection_volume_l,
    normal_consistency,
    point_to_surface_distance,
    sample_surface,
    v_iou,
)
from multiply.evaluation.image import psnr, ssim
from multiply.evaluation.loaders import (
    SceneRecord,
    load_cameras,
    load_record,
    read_image,
    read_mask,
)
from multiply.evaluation.lpips import FETCH_COMMAND, LPIPS, LPIPSWeightsMissing
from multiply.evaluation.pose import contact_distance_mm, mpjpe_mm, mve_mm, pcdr
from multiply.evaluation.segmentation import mask_scores
from multiply.progress import MultiplyError
from multiply.rendering.camera import Camera
from multiply.rendering.raster import interpolate, rasterize

__all__ = ["PROTOCOL", "evaluate"]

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

PROTOCOL = {
    "chamfer_samples": CHAMFER_SAMPLES,
    "nc_samples": CHAMFER_SAMPLES,
    "p2s_samples": P2S_SAMPLES,
    "viou_pitch_m": VIOU_PITCH,
    "contact_threshold_m": CONTACT_THRESHOLD,
    "contact_surface": CONTACT_SURFACE,
    "contact_body_radius_m": CONTACT_BODY_RADIUS,
    "max_contact_pairs_per_frame": MAX_CONTACT_PAIRS,
    "pcdr_threshold_m": PCDR_THRESHOLD,
    "psnr_cap_db": PSNR_CAP_DB,
    "image_crop": "bbox of the union of gt and predicted person masks, background black",
}

GEOMETRY = ("v_iou", "chamfer_cm", "p2s_cm", "nc")
SEGMENTATION = ("seg_iou", "seg_precision", "seg_recall", "seg_f1")
PERSON_METRICS = (*GEOMETRY, "mpjpe_mm", "mve_mm", "cd_mm", "pcdr", *SEGMENTATION)
IMAGE_METRICS = ("psnr", "ssim", "lpips")
SCENE_METRICS = (*GEOMETRY, *IMAGE_METRICS, "mpjpe_mm", "mve_mm", "cd_mm", "pcdr", "interpenetration_l", *SEGMENTATION)
ALIGNED_METRICS = (*GEOMETRY, "mpjpe_mm")
COCO_HIPS = (11, 12)


def _mean(values) -> float | None:
    """Mean of the finite values, None when there is none."""
    arr = np.asarray([v for v in values if v is not None], dtype=np.float64)
    arr = arr[np.isfinite(arr)]
    return float(arr.mean()) if arr.size else None


def _finite(x: float) -> float | None:
    return float(x) if x is not None and math.isfinite(x) else None


@lru_cache(maxsize=1)
def _anny():
    from multiply.body.anny_body import AnnyBody

    return AnnyBody()


# ----------------------------------------------------------------------------- frames, people


def select_frames(pred: SceneRecord, gt: SceneRecord, max_frames: int) -> list[int]:
    """The frames :func:`evaluate` scores: up to ``max_frames`` spread evenly over the shared ones."""
    common = sorted(set(pred.frame_ids.tolist()) & set(gt.frame_ids.tolist()))
    if not common:
        raise MultiplyError(
            "invalid_input",
            f"the reconstruction ({pred.root}) and the ground truth ({gt.root}) share no frame",
        )
    n = min(max_frames, len(common))
    picks = np.unique(np.linspace(0, len(common) - 1, n).round().astype(int))
    return [int(common[i]) for i in picks]


def _centroid(rec: SceneRecord, p: int, frame: int) -> np.ndarray:
    """A person's 3D centre at ``frame`` (mesh vertices, else joints / keypoints / translation)."""
    mesh = rec.meshes[p] if p < len(rec.meshes) else None
    if mesh is not None and not mesh.empty and mesh.has(frame):
        return mesh.at(frame).mean(axis=0)
    r = rec.row(frame)
    for arr in (rec.joints, rec.keypoints):
        if arr is not None:
            return np.asarray(arr[r, p]).mean(axis=0)
    if rec.translation is not None:
        c = np.asarray(rec.translation[r, p], np.float64)
        return c if rec.to_gt_world is None else _transform(c, rec.to_gt_world[int(frame)])
    return np.full(3, np.nan)


def _transform(points: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Points [..., 3] through the 4x4 rigid transform ``M``, in float64."""
    return np.asarray(points, np.float64) @ M[:3, :3].T + M[:3, 3]


def _into_gt_world(pred: SceneRecord, gt_cams: list[Camera]) -> None:
    """Move a reconstruction that has its own cameras into the ground truth's world, per frame.

    A raw-video run lives in its camera's frame; a point there is compared with the ground
    truth in camera space, so ``X_gt = R_g^T (R_p X + t_p - t_g)`` for each frame's cameras.
    For ``--init-from`` runs both cameras agree and this is the identity. Intrinsics are not
    used: a wrong focal length shows up as wrong depths, which the metrics should see.
    """
    if pred.cameras is None:
        return
    missing = [int(f) for f in pred.frame_ids if int(f) not in pred.cameras or int(f) >= len(gt_cams)]
    if missing:
        raise MultiplyError("invalid_input", f"{pred.root}/cameras.json or the ground truth lacks cameras of frames {missing[:5]}")
    pred.to_gt_world = {}
    for f in map(int, pred.frame_ids):
        cp, cg = pred.cameras[f], gt_cams[f]
        Rp, tp = cp.R.double().numpy(), cp.t.double().numpy()
        Rg, tg = cg.R.double().numpy(), cg.t.double().numpy()
        M = np.eye(4)
        M[:3, :3], M[:3, 3] = Rg.T @ Rp, Rg.T @ (tp - tg)
        pred.to_gt_world[f] = M

    for arr in (pred.joints, pred.keypoints):
        if arr is not None:
            for r, f in enumerate(pred.frame_ids):
                arr[r] = _transform(arr[r], pred.to_gt_world[int(f)])
    for mesh in pred.meshes:
        if mesh is not None and not mesh.empty:
            mesh.vertices = mesh.vertices.copy()
            for r, f in enumerate(mesh.frame_ids):
                if int(f) in pred.to_gt_world:
                    mesh.vertices[r] = _transform(mesh.vertices[r], pred.to_gt_world[int(f)])


def _match(pred: SceneRecord, gt: SceneRecord, frames: list[int]) -> tuple[list[int | None], str]:
    """For each gt person, the index of its predicted person (None: missed), and the method."""
    if pred.ids_from_gt and pred.num_people == gt.num_people and set(pred.person_ids) == set(gt.person_ids):
        return [pred.person_ids.index(pid) for pid in gt.person_ids], "id"
    cost = np.zeros((gt.num_people, pred.num_people))
    for g in range(gt.num_people):
        for p in range(pred.num_people):
            d = [np.linalg.norm(_centroid(pred, p, f) - _centroid(gt, g, f)) for f in frames]
            d = np.asarray(d)
            cost[g, p] = d[np.isfinite(d)].mean() if np.isfinite(d).any() else 1e6
    match: list[int | None] = [None] * gt.num_people
    if cost.size:
        rows, cols = linear_sum_assignment(cost)
        for g, p in zip(rows, cols, strict=True):
            match[int(g)] = int(p)
    return match, "hungarian"


# ----------------------------------------------------------------------------- geometry


def _camera_mesh(vertices: np.ndarray, faces: np.ndarray, cam: Camera) -> trimesh.Trimesh:
    R, t = cam.R.double().numpy(), cam.t.double().numpy()
    return trimesh.Trimesh(np.asarray(vertices, np.float64) @ R.T + t, faces, process=False)


def _p2s_cm(pred: trimesh.Trimesh, gt_fine: trimesh.Trimesh) -> float:
    """:func:`geometry.p2s_cm` with ``P2S_SAMPLES`` samples, against a subdivided gt mesh.

    Splitting gt faces at edge midpoints leaves the surface (the set of points) unchanged, so
    the exact distances are the same; smaller faces only make the KD-tree certificate succeed
    sooner.
    """
    points, _ = sample_surface(pred, P2S_SAMPLES, 0)
    return float(point_to_surface_distance(points, gt_fine).mean() * 100.0)


def _geometry(pred: trimesh.Trimesh, gt: trimesh.Trimesh, gt_fine: trimesh.Trimesh) -> dict:
    return {
        "v_iou": v_iou(pred, gt, pitch=VIOU_PITCH),
        "chamfer_cm": chamfer_cm(pred, gt, n=CHAMFER_SAMPLES),
        "p2s_cm": _p2s_cm(pred, gt_fine),
        "nc": normal_consistency(pred, gt, n=CHAMFER_SAMPLES),
    }


def _geometry_person(pred: SceneRecord, gt: SceneRecord, g: int, p: int | None, frames, cams):
    """Per-frame primary and centroid-aligned geometry of gt person ``g``; (lists, note)."""
    primary: dict[str, list] = {k: [] for k in GEOMETRY}
    aligned: dict[str, list] = {k: [] for k in GEOMETRY}
    gmesh = gt.meshes[g]
    if p is None:
        return primary, aligned, "person not reconstructed (no match)"
    pmesh = pred.meshes[p]
    if gmesh is None or gmesh.empty:
        return primary, aligned, "no ground-truth mesh for this person"
    if pmesh is None:
        return primary, aligned, "no people/<id>/posed.npz for this person"
    if pmesh.empty:
        return primary, aligned, "the reconstructed mesh is empty"
    missing = 0
    for f in frames:
        if not pmesh.has(f):
            missing += 1
            continue
        cam = cams[f]
        gm = _camera_mesh(gmesh.at(f), gmesh.faces, cam)
        pm = _camera_mesh(pmesh.at(f), pmesh.faces, cam)
        v, fc = trimesh.remesh.subdivide_to_size(gm.vertices, gm.faces, max_edge=P2S_MAX_EDGE)
        fine = trimesh.Trimesh(v, fc, process=False)
        for k, val in _geometry(pm, gm, fine).items():
            primary[k].append(val)
        for k, val in _geometry(align_centroid(pm, gm), gm, fine).items():
            aligned[k].append(val)
    note = f"posed mesh missing in {missing} evaluated frames" if missing == len(frames) else None
    return primary, aligned, note


# ----------------------------------------------------------------------------- bodies


def _to_camera(points: np.ndarray, cams: list[Camera], frames: list[int]) -> np.ndarray:
    """[T, ..., N, 3] world points of the evaluated frames -> each frame's camera space."""
    out = np.empty_like(np.asarray(points, dtype=np.float64))
    for i, f in enumerate(frames):
        R, t = cams[f].R.double().numpy(), cams[f].t.double().numpy()
        out[i] = np.asarray(points[i], dtype=np.float64) @ R.T + t
    return out


def _joint_set(pred: SceneRecord, gt: SceneRecord) -> tuple[str | None, str | None]:
    """Which joints MPJPE uses ('anny-21' or 'coco-17'), or (None, reason)."""
    if pred.body_model == "anny" and pred.joints is not None and gt.joints is not None:
        if pred.joints.shape[-2] == gt.joints.shape[-2]:
            return "anny-21", None
    if pred.keypoints is not None and gt.keypoints is not None:
        return "coco-17", None
    return None, "no comparable joints (poses.npz joints/keypoints or gt keypoints.npz missing)"


def _joints(rec: SceneRecord, kind: str, p: int, frames: list[int]) -> np.ndarray:
    arr = rec.joints if kind == "anny-21" else rec.keypoints
    return np.stack([np.asarray(arr[rec.row(f), p], dtype=np.float64) for f in frames])


def _naked(rec: SceneRecord, p: int, frames: list[int]) -> np.ndarray:
    """[T, V, 3] world vertices of the Anny body posed with the record's parameters."""
    body = _anny()
    rows = [rec.row(f) for f in frames]
    shape = torch.as_tensor(np.asarray(rec.shape[p], np.float32)).expand(len(rows), -1)
    pose = torch.as_tensor(np.asarray(rec.pose[rows, p], np.float32))
    trans = torch.as_tensor(np.asarray(rec.translation[rows, p], np.float32))
    with torch.no_grad():
        verts = body(shape.contiguous(), pose, trans).vertices.double().numpy()
    if rec.to_gt_world is not None:  # a reconstruction in its own camera's world
        for i, f in enumerate(frames):
            verts[i] = _transform(verts[i], rec.to_gt_world[int(f)])
    return verts


def _body_reason(rec: SceneRecord, what: str) -> str | None:
    if rec.body_model != "anny":
        return f"{what} body model is {rec.body_model!r}; MVE/CD need Anny parameters"
    if rec.shape is None or rec.pose is None or rec.translation is None:
        return f"{what} has no shape/pose/translation"
    return None


def _clothed(gt: SceneRecord, g: int, frames: list[int], cams) -> np.ndarray | None:
    """[T, V, 3] camera-space gt clothed vertices, or None (no mesh, or contact on naked)."""
    mesh = gt.meshes[g]
    if CONTACT_SURFACE != "clothed" or mesh is None or mesh.empty:
        return None
    if not all(mesh.has(f) for f in frames):
        return None
    return _to_camera(np.stack([mesh.at(f) for f in frames]), cams, frames)


def _close_pairs(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """[K, 2] index pairs (i in a, j in b) of points closer than CONTACT_THRESHOLD."""
    sparse = cKDTree(a).sparse_distance_matrix(cKDTree(b), CONTACT_THRESHOLD, output_type="ndarray")
    keep = sparse["v"] < CONTACT_THRESHOLD
    return np.stack([sparse["i"][keep], sparse["j"][keep]], axis=1).astype(np.int64)


def _to_body(clothed: np.ndarray, naked: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Nearest naked-body vertex of clothed vertices ``idx`` (-1 beyond CONTACT_BODY_RADIUS)."""
    d, j = cKDTree(naked).query(clothed[idx])
    return np.where(d <= CONTACT_BODY_RADIUS, j, -1)


def _contacts(naked_a, naked_b, clothed_a, clothed_b, seed: int) -> np.ndarray:
    """[K, 2] naked-body vertex pairs (i on a, j on b) in contact in one frame, subsampled."""
    touching = None if clothed_a is None or clothed_b is None else _close_pairs(clothed_a, clothed_b)
    if touching is None:
        pairs = _close_pairs(naked_a, naked_b)
    elif len(touching) == 0:
        pairs = touching
    else:
        ua, ia = np.unique(touching[:, 0], return_inverse=True)
        ub, ib = np.unique(touching[:, 1], return_inverse=True)
        pairs = np.stack([_to_body(clothed_a, naked_a, ua)[ia.reshape(-1)],
                          _to_body(clothed_b, naked_b, ub)[ib.reshape(-1)]], axis=1)
        pairs = np.unique(pairs[(pairs >= 0).all(axis=1)], axis=0).reshape(-1, 2)
    if len(pairs) > MAX_CONTACT_PAIRS:
        pick = np.random.default_rng(seed).choice(len(pairs), MAX_CONTACT_PAIRS, replace=False)
        pairs = pairs[np.sort(pick)]
    return pairs


def _pelvis_depths(rec: SceneRecord, kind: str, p: int | None, frames, cams) -> np.ndarray:
    """[T] camera-space z of the pelvis (Anny joint 0, or the COCO hip midpoint); nan if None."""
    if p is None:
        return np.full(len(frames), np.nan)
    j = _to_camera(_joints(rec, kind, p, frames), cams, frames)
    pelvis = j[:, 0] if kind == "anny-21" else j[:, list(COCO_HIPS)].mean(axis=1)
    return pelvis[:, 2]


# ----------------------------------------------------------------------------- images


def _render(pred: SceneRecord, frame: int, cam: Camera) -> tuple[np.ndarray, np.ndarray, bool]:
    """Predicted meshes drawn into ``cam`` with vertex colours: (rgb [H, W, 3], fg, had colours)."""
    verts, faces, colours, coloured = [], [], [], True
    for mesh in pred.meshes:
        if mesh is None or mesh.empty or not mesh.has(frame):
            continue
        verts.append(torch.from_numpy(np.asarray(mesh.at(frame), np.float32)))
        faces.append(torch.from_numpy(mesh.faces))
        if mesh.colors is None or len(mesh.colors) != mesh.vertices.shape[1]:
            coloured = False
            colours.append(torch.full((mesh.vertices.shape[1], 3), 0.5))
        else:
            colours.append(torch.from_numpy(np.asarray(mesh.colors[:, :3], np.float32) / 255.0))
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
    out = {k: None for k in IMAGE_METRICS}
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
        a = np.where(p_fg[..., None], p_img, 0.0)[box]
        b = np.where(gt_fg[..., None], gt_img, 0.0)[box]
        vals["psnr"].append(min(psnr(a, b), PSNR_CAP_DB))
        if min(a.shape[:2]) >= 11:
            vals["ssim"].append(ssim(a, b))
        if model is not None and min(a.shape[:2]) >= 32:
            vals["lpips"].append(model.distance(a, b))
    for k in IMAGE_METRICS:
        out[k] = _mean(vals[k])
        if out[k] is None and k not in notes:
            notes[k] = "no novel-view frame could be compared (images, masks or crop too small)"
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


# ----------------------------------------------------------------------------- driver


def evaluate(recon_dir: Path, gt_dir: Path, max_frames: int = 8) -> dict:
    """Score a reconstruction (or a ground truth) against a synthetic ground truth.

    Returns a JSON-ready dict: scene means of every metric (None where it cannot be computed,
    with the reason under ``notes``), ``aligned`` (centroid-aligned geometry and MPJPE),
    ``per_person``, ``frames_evaluated`` and the protocol constants. Raises
    ``MultiplyError('invalid_input')`` when a directory is not what it should be. Nothing is
    written to stdout (libraries' banners, e.g. warp's when Anny loads, go to stderr), so
    ``multiply evaluate --json`` prints only the JSON object.
    """
    with contextlib.redirect_stdout(sys.stderr):
        return _evaluate(Path(recon_dir), Path(gt_dir), max_frames)


def _evaluate(recon_dir: Path, gt_dir: Path, max_frames: int) -> dict:
    if max_frames < 1:
        raise MultiplyError("invalid_options", f"--frames must be at least 1, got {max_frames}")
    gt = load_record(Path(gt_dir), "ground truth")
    pred = load_record(Path(recon_dir), "reconstruction")
    if gt.num_people == 0:
        raise MultiplyError("invalid_input", f"{gt.root}: the ground truth contains no people")
    cams = load_cameras(gt.root / "cameras.json")
    if len(cams) < len(gt.frame_ids):
        raise MultiplyError("invalid_input", f"{gt.root}/cameras.json has fewer cameras than frames")
    _into_gt_world(pred, cams)
    frames = select_frames(pred, gt, max_frames)
    match, method = _match(pred, gt, frames)
    notes: dict[str, str] = {}
    people = [{"id": gt.person_ids[g], "matched_id": None if p is None else pred.person_ids[p],
               "notes": {}} for g, p in enumerate(match)]
    pooled: dict[str, list] = {k: [] for k in (*PERSON_METRICS, *(f"aligned.{m}" for m in ALIGNED_METRICS))}

    # Geometry (primary: camera space; aligned: per-person centroid).
    for g, p in enumerate(match):
        prim, al, note = _geometry_person(pred, gt, g, p, frames, cams)
        person = people[g]
        person["aligned"] = {}
        for k in GEOMETRY:
            person[k] = _mean(prim[k])
            person["aligned"][k] = _mean(al[k])
            pooled[k] += prim[k]
            pooled[f"aligned.{k}"] += al[k]
            if person[k] is None:
                person["notes"][k] = note or "not computable"

    # Joints: MPJPE (camera space, and root/centroid aligned) and PCDR on pelvis depths.
    kind, reason = _joint_set(pred, gt)
    depth_pred = np.full((len(frames), gt.num_people), np.nan)
    depth_gt = np.full((len(frames), gt.num_people), np.nan)
    for g, p in enumerate(match):
        person = people[g]
        if kind is None or p is None:
            person["mpjpe_mm"] = person["aligned"]["mpjpe_mm"] = None
            person["notes"]["mpjpe_mm"] = reason or "person not reconstructed (no match)"
            continue
        jp = _to_camera(_joints(pred, kind, p, frames), cams, frames)
        jg = _to_camera(_joints(gt, kind, g, frames), cams, frames)
        person["mpjpe_mm"] = mpjpe_mm(jp, jg)
        align = "root" if kind == "anny-21" else "centroid"
        person["aligned"]["mpjpe_mm"] = mpjpe_mm(jp, jg, align=align)
        pooled["mpjpe_mm"].append(person["mpjpe_mm"])
        pooled["aligned.mpjpe_mm"].append(person["aligned"]["mpjpe_mm"])
        depth_pred[:, g] = _pelvis_depths(pred, kind, p, frames, cams)
        depth_gt[:, g] = _pelvis_depths(gt, kind, g, frames, cams)
    if kind is None:
        notes["mpjpe_mm"] = notes["aligned.mpjpe_mm"] = notes["pcdr"] = reason

    scene_pcdr = _pcdr(people, depth_pred, depth_gt, notes, kind)
    scene_mve, scene_cd, scene_cd_gt = _bodies(pred, gt, match, frames, cams, people, notes)

    for g, p in enumerate(match):
        scores, note = _segmentation(pred, gt, g, p, frames)
        for k in SEGMENTATION:
            people[g][k] = _mean(scores[k])
            pooled[k] += scores[k]
            if people[g][k] is None:
                people[g]["notes"][k] = note or "not computable"
        if note and people[g][SEGMENTATION[0]] is not None:
            people[g]["notes"]["segmentation"] = note

    result: dict = {k: None for k in SCENE_METRICS}
    for k in (*GEOMETRY, "mpjpe_mm", *SEGMENTATION):
        result[k] = _mean(pooled[k])
    result.update(mve_mm=scene_mve, cd_mm=scene_cd, pcdr=scene_pcdr)
    result["mesh_seg_iou"] = _mesh_seg_iou(pred, gt, match, frames)
    if result["mesh_seg_iou"] is None:
        notes["mesh_seg_iou"] = "the reconstruction has no mesh_masks/ directory"
    result["cd_gt_mm"] = scene_cd_gt  # the same pairs measured on the gt bodies: CD's floor
    result["interpenetration_l"] = _interpenetration(pred, frames)
    result["interpenetration_gt_l"] = _interpenetration(gt, frames)  # clothed gt surfaces: the floor
    if result["interpenetration_l"] is None:
        notes["interpenetration_l"] = "fewer than two people with posed meshes in the evaluated frames"
    result.update(_novel_view(pred, gt, frames, notes))
    result["aligned"] = {k: _mean(pooled[f"aligned.{k}"]) for k in ALIGNED_METRICS}

    # Every null scene metric gets a reason (the first per-person one when there is one).
    for k in SCENE_METRICS:
        if result[k] is None and k not in notes:
            reasons = [pp["notes"].get(k) for pp in people if pp["notes"].get(k)]
            notes[k] = reasons[0] if reasons else "not computable"
    for k in ALIGNED_METRICS:
        if result["aligned"][k] is None and f"aligned.{k}" not in notes:
            notes[f"aligned.{k}"] = notes.get(k, "not computable")
    if result["cd_gt_mm"] is None:
        notes["cd_gt_mm"] = notes["cd_mm"]
    for k, v in list(notes.items()):
        if v is None:
            del notes[k]

    unmatched = [pid for i, pid in enumerate(pred.person_ids) if i not in match]
    result.update(
        per_person=[_ordered(pp) for pp in people],
        frames_evaluated=frames,
        matching=method,
        unmatched_reconstructed_ids=unmatched,
        num_people={"ground_truth": gt.num_people, "reconstruction": pred.num_people},
        mpjpe_joints=kind,
        reconstruction_is_ground_truth=pred.is_gt,
        protocol=PROTOCOL,
        notes=notes,
    )
    if unmatched:
        notes["unmatched_reconstructed_ids"] = (
            "reconstructed people without a ground-truth match are not scored per person; "
            "they are still drawn in the novel view"
        )
    return _jsonable(result)


def _ordered(person: dict) -> dict:
    out = {"id": person["id"], "matched_id": person["matched_id"]}
    out |= {k: person.get(k) for k in PERSON_METRICS}
    out["aligned"] = {k: person["aligned"].get(k) for k in ALIGNED_METRICS}
    out["notes"] = person["notes"]
    return out


def _interpenetration(rec: SceneRecord, frames: list[int]) -> float | None:
    """Mean over frames of the summed pairwise volume (litres) inside two people's posed meshes."""
    per_frame = []
    for f in frames:
        meshes = [trimesh.Trimesh(m.at(f), m.faces, process=False)
                  for m in rec.meshes if m is not None and not m.empty and m.has(f)]
        if len(meshes) < 2:
            continue
        per_frame.append(sum(intersection_volume_l(a, b, pitch=VIOU_PITCH)
                             for i, a in enumerate(meshes) for b in meshes[i + 1:]))
    return _mean(per_frame)


def _pcdr(people: list[dict], depth_pred: np.ndarray, depth_gt: np.ndarray, notes: dict, kind) -> float | None:
    """Scene PCDR (all pairs) and per-person PCDR (the pairs a person belongs to)."""
    P = depth_gt.shape[1]
    if P < 2:
        notes["pcdr"] = "needs at least two people in the ground truth"
        for person in people:
            person["pcdr"] = None
            person["notes"]["pcdr"] = notes["pcdr"]
        return None
    scene = _finite(pcdr(depth_pred, depth_gt, PCDR_THRESHOLD))
    if scene is None and kind is not None:
        notes["pcdr"] = "no pair of people with depths in both (people not reconstructed)"
    for a, person in enumerate(people):
        correct = total = 0.0
        for b in range(P):
            if b == a:
                continue
            pair = [a, b]
            ok = np.isfinite(depth_pred[:, pair]).all(1) & np.isfinite(depth_gt[:, pair]).all(1)
            if ok.any():
                correct += pcdr(depth_pred[:, pair], depth_gt[:, pair], PCDR_THRESHOLD) * ok.sum()
                total += ok.sum()
        person["pcdr"] = correct / total if total else None
        if person["pcdr"] is None:
            person["notes"]["pcdr"] = notes.get("pcdr") or "no depth relation for this person"
    return scene


def _bodies(pred, gt, match, frames, cams, people, notes) -> tuple[float | None, ...]:
    """MVE per person, and CD per pair of people (gt contact pairs, predicted naked bodies)."""
    reason = _body_reason(pred, "the reconstruction") or _body_reason(gt, "the ground truth")
    if reason is not None:
        notes["mve_mm"] = notes["cd_mm"] = reason
        for person in people:
            person["mve_mm"] = person["cd_mm"] = None
            person["notes"]["mve_mm"] = person["notes"]["cd_mm"] = reason
        return None, None, None
    naked_gt, naked_pred = {}, {}
    mve = []
    for g, p in enumerate(match):
        person = people[g]
        naked_gt[g] = _to_camera(_naked(gt, g, frames), cams, frames)
        if p is None:
            person["mve_mm"] = None
            person["notes"]["mve_mm"] = "person not reconstructed (no match)"
            continue
        naked_pred[g] = _to_camera(_naked(pred, p, frames), cams, frames)
        person["mve_mm"] = mve_mm(naked_pred[g], naked_gt[g])
        mve.append(person["mve_mm"])
    # Contact pairs between every two gt people, then their predicted distances.
    clothed = {g: _clothed(gt, g, frames, cams) for g in range(len(match))}
    used = set()
    sums = {g: [0.0, 0] for g in range(len(match))}
    total, total_gt, count, skipped = 0.0, 0.0, 0, False
    for a in range(len(match)):
        for b in range(a + 1, len(match)):
            both = clothed[a] is not None and clothed[b] is not None
            used.add("clothed" if both else "naked")
            ca = clothed[a] if both else [None] * len(frames)
            cb = clothed[b] if both else [None] * len(frames)
            pairs = [_contacts(naked_gt[a][i], naked_gt[b][i], ca[i], cb[i], seed=f)
                     for i, f in enumerate(frames)]
            n = sum(len(x) for x in pairs)
            if n == 0:
                continue
            if a not in naked_pred or b not in naked_pred:
                skipped = True
                continue
            d = contact_distance_mm(naked_pred[a], naked_pred[b], pairs)
            total, count = total + d * n, count + n
            total_gt += contact_distance_mm(naked_gt[a], naked_gt[b], pairs) * n
            for g in (a, b):
                sums[g][0] += d * n
                sums[g][1] += n
    if count == 0:
        notes["cd_mm"] = (
            "contact pairs involve people that were not reconstructed" if skipped else
            f"no contact in the ground truth (no body-vertex pair of two people closer than "
            f"{CONTACT_THRESHOLD * 100:g} cm on the {'/'.join(sorted(used)) or 'naked'} gt surface "
            f"in the evaluated frames)"
        )
    for g, person in enumerate(people):
        s, n = sums[g]
        person["cd_mm"] = s / n if n else None
        if person["cd_mm"] is None:
            person["notes"]["cd_mm"] = (
                "person not reconstructed (no match)" if match[g] is None
                else "no ground-truth contact involving this person"
            )
    if not count:
        return _mean(mve), None, None
    return _mean(mve), total / count, total_gt / count


def _jsonable(value):
    """Python floats / ints / lists only; non-finite floats become None."""
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    return value
