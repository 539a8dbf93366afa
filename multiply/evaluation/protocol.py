"""The evaluation protocol behind ``multiply evaluate OUT GT_DIR``.

:func:`evaluate` reads a reconstruction (or a ground truth standing in for one) and a synthetic
ground truth, picks ``max_frames`` evenly spaced frames present in both, matches people, and
computes every metric of :mod:`multiply.evaluation` per person and frame. The full protocol
(sample counts, matching, crops, what a null means) is in ``docs/evaluation.md``, section
*Protocol*.
"""

from __future__ import annotations

import contextlib
import math
import sys
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

from multiply.evaluation.geometry import depth_scale
from multiply.evaluation.loaders import SceneRecord, load_cameras, load_record
from multiply.evaluation.pose import mpjpe_mm
from multiply.evaluation.protocol_bodies import (
    _bodies,
    _interpenetration,
    _joint_set,
    _joints,
    _pcdr,
    _pelvis_depths,
    _to_camera,
)
from multiply.evaluation.protocol_common import (
    CHAMFER_SAMPLES,
    CONTACT_BODY_RADIUS,
    CONTACT_SURFACE,
    CONTACT_THRESHOLD,
    GEOMETRY,
    IMAGE_METRICS,
    MAX_CONTACT_PAIRS,
    P2S_SAMPLES,
    PCDR_THRESHOLD,
    PSNR_CAP_DB,
    SEGMENTATION,
    VIOU_PITCH,
    _mean,
    _transform,
)
from multiply.evaluation.protocol_geometry import PLACEMENTS, _geometry_person
from multiply.evaluation.protocol_views import (
    _mesh_seg_iou,
    _novel_view,
    _segmentation,
)
from multiply.progress import MultiplyError
from multiply.rendering.camera import Camera

__all__ = ["PROTOCOL", "evaluate"]

# The sample counts, thresholds and caps of the default run (see docs/evaluation.md, "Protocol")
# are defined in protocol_common.py, the per-concern scorers in protocol_geometry.py,
# protocol_bodies.py and protocol_views.py; import a helper from the module that defines it.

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

PERSON_METRICS = (*GEOMETRY, "mpjpe_mm", "mve_mm", "cd_mm", "pcdr", *SEGMENTATION)
SCENE_METRICS = (*GEOMETRY, *IMAGE_METRICS, "mpjpe_mm", "mve_mm", "cd_mm", "pcdr", "interpenetration_l", *SEGMENTATION)
ALIGNED_METRICS = (*GEOMETRY, "mpjpe_mm")
# The aligned placements (protocol_geometry.PLACEMENTS less "primary"), each reported as its own block.
ALIGNMENTS = tuple(name for name in PLACEMENTS if name != "primary")


def _depth_aligned_joints(jp: np.ndarray, jg: np.ndarray) -> np.ndarray:
    """Camera-frame joints [F, J, 3] scaled per frame about the camera centre so that their
    centroid is as far from the camera as the truth's (:func:`geometry.depth_scale`, as
    :func:`geometry.align_depth` does for meshes)."""
    scales = [depth_scale(p.mean(0), g.mean(0)) for p, g in zip(jp, jg, strict=True)]
    return jp * np.asarray(scales, dtype=jp.dtype)[:, None, None]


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
    pooled: dict[str, list] = {
        k: [] for k in (*PERSON_METRICS, *(f"{b}.{m}" for b in ALIGNMENTS for m in ALIGNED_METRICS))
    }

    # Geometry under each placement (protocol_geometry.PLACEMENTS); primary values sit on the person itself.
    for g, p in enumerate(match):
        scores, note = _geometry_person(pred, gt, g, p, frames, cams)
        person = people[g]
        for placement, values in scores.items():
            target = person if placement == "primary" else person.setdefault(placement, {})
            for k in GEOMETRY:
                target[k] = _mean(values[k])
                pooled[k if placement == "primary" else f"{placement}.{k}"] += values[k]
        for k in GEOMETRY:
            if person[k] is None:
                person["notes"][k] = note or "not computable"

    # Joints: MPJPE (camera space, and root/centroid aligned) and PCDR on pelvis depths.
    kind, reason = _joint_set(pred, gt)
    depth_pred = np.full((len(frames), gt.num_people), np.nan)
    depth_gt = np.full((len(frames), gt.num_people), np.nan)
    for g, p in enumerate(match):
        person = people[g]
        if kind is None or p is None:
            person["mpjpe_mm"] = person["aligned"]["mpjpe_mm"] = person["depth_aligned"]["mpjpe_mm"] = None
            person["notes"]["mpjpe_mm"] = reason or "person not reconstructed (no match)"
            continue
        jp = _to_camera(_joints(pred, kind, p, frames), cams, frames)
        jg = _to_camera(_joints(gt, kind, g, frames), cams, frames)
        person["mpjpe_mm"] = mpjpe_mm(jp, jg)
        align = "root" if kind == "anny-21" else "centroid"
        person["aligned"]["mpjpe_mm"] = mpjpe_mm(jp, jg, align=align)
        pooled["mpjpe_mm"].append(person["mpjpe_mm"])
        pooled["aligned.mpjpe_mm"].append(person["aligned"]["mpjpe_mm"])
        person["depth_aligned"]["mpjpe_mm"] = mpjpe_mm(_depth_aligned_joints(jp, jg), jg)
        pooled["depth_aligned.mpjpe_mm"].append(person["depth_aligned"]["mpjpe_mm"])
        depth_pred[:, g] = _pelvis_depths(pred, kind, p, frames, cams)
        depth_gt[:, g] = _pelvis_depths(gt, kind, g, frames, cams)
    if kind is None:
        notes["mpjpe_mm"] = notes["aligned.mpjpe_mm"] = notes["depth_aligned.mpjpe_mm"] = notes["pcdr"] = reason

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
    for b in ALIGNMENTS:
        result[b] = {k: _mean(pooled[f"{b}.{k}"]) for k in ALIGNED_METRICS}

    # Every null scene metric gets a reason (the first per-person one when there is one).
    for k in SCENE_METRICS:
        if result[k] is None and k not in notes:
            reasons = [pp["notes"].get(k) for pp in people if pp["notes"].get(k)]
            notes[k] = reasons[0] if reasons else "not computable"
    for b in ALIGNMENTS:
        for k in ALIGNED_METRICS:
            if result[b][k] is None and f"{b}.{k}" not in notes:
                notes[f"{b}.{k}"] = notes.get(k, "not computable")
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
    for b in ALIGNMENTS:
        out[b] = {k: person[b].get(k) for k in ALIGNED_METRICS}
    out["notes"] = person["notes"]
    return out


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
