"""Per-person geometry of the evaluation protocol: V-IoU, Chamfer, P2S and normal consistency.

Both meshes of a person are moved into each evaluated frame's gt camera and scored there
(primary), after centroid alignment and after depth alignment (:data:`PLACEMENTS`). Split out
of :mod:`multiply.evaluation.protocol`, which calls :func:`_geometry_person` per matched
person and pools the values.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import trimesh

from multiply.evaluation.geometry import (
    align_centroid,
    align_depth,
    chamfer_cm,
    normal_consistency,
    point_to_surface_distance,
    sample_surface,
    v_iou,
)
from multiply.evaluation.loaders import SceneRecord
from multiply.evaluation.protocol_common import (
    CHAMFER_SAMPLES,
    GEOMETRY,
    P2S_MAX_EDGE,
    P2S_SAMPLES,
    VIOU_PITCH,
)
from multiply.rendering.camera import Camera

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


# How each person's mesh is placed before scoring: "primary" as reconstructed (camera space),
# "aligned" moved so its centroid meets the truth's (position error removed), "depth_aligned"
# scaled about the camera centre to the truth's distance (only monocular scale removed).
PLACEMENTS: dict[str, Callable[[trimesh.Trimesh, trimesh.Trimesh], trimesh.Trimesh]] = {
    "primary": lambda pred, gt: pred,
    "aligned": align_centroid,
    "depth_aligned": align_depth,
}


def _geometry_person(
    pred: SceneRecord, gt: SceneRecord, g: int, p: int | None, frames, cams
) -> tuple[dict[str, dict[str, list[float]]], str | None]:
    """Per-frame geometry of gt person ``g`` under each of :data:`PLACEMENTS`:
    ``({placement: {metric: [value per frame]}}, note)``; the lists are empty, with the reason
    in ``note``, when the person cannot be scored."""
    scores: dict[str, dict[str, list[float]]] = {name: {k: [] for k in GEOMETRY} for name in PLACEMENTS}
    gmesh = gt.meshes[g]
    if p is None:
        return scores, "person not reconstructed (no match)"
    pmesh = pred.meshes[p]
    if gmesh is None or gmesh.empty:
        return scores, "no ground-truth mesh for this person"
    if pmesh is None:
        return scores, "no people/<id>/posed.npz for this person"
    if pmesh.empty:
        return scores, "the reconstructed mesh is empty"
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
        for name, place in PLACEMENTS.items():
            for k, val in _geometry(place(pm, gm), gm, fine).items():
                scores[name][k].append(val)
    note = f"posed mesh missing in {missing} evaluated frames" if missing == len(frames) else None
    return scores, note
