"""Body and interaction metrics of the evaluation protocol: joints, naked bodies and contact.

MPJPE's joint sets and pelvis depths (for PCDR), the Anny naked bodies behind MVE and CD, the
contact pairs found on the gt clothed (or naked) surfaces, and interpenetration of the posed
meshes. Split out of :mod:`multiply.evaluation.protocol`, which calls these per scene.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import torch
import trimesh
from scipy.spatial import cKDTree

from multiply.evaluation.geometry import intersection_volume_l
from multiply.evaluation.loaders import SceneRecord
from multiply.evaluation.pose import contact_distance_mm, mve_mm, pcdr
from multiply.evaluation.protocol_common import (
    COCO_HIPS,
    CONTACT_BODY_RADIUS,
    CONTACT_SURFACE,
    CONTACT_THRESHOLD,
    MAX_CONTACT_PAIRS,
    PCDR_THRESHOLD,
    VIOU_PITCH,
    _finite,
    _mean,
    _transform,
)
from multiply.rendering.camera import Camera


@lru_cache(maxsize=1)
def _anny():
    from multiply.body.anny_body import AnnyBody

    return AnnyBody()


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
