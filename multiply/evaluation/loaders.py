"""Readers for the two directories ``multiply evaluate`` compares.

* a **ground truth** written by ``multiply synth`` (``GT_DIR`` = ``SCENE/gt``, or the scene root
  that contains ``gt/``; the novel camera lives in the sibling ``SCENE/novel``), and
* a **reconstruction** written by ``multiply reconstruct`` (``OUT/poses.npz``,
  ``OUT/people/<id>/posed.npz``, ``OUT/masks/``).

Both are read into one :class:`SceneRecord`, so a ground-truth directory can stand in for a
reconstruction (it then scores perfectly). Everything stays in the files' world frame here; the
protocol moves it into each frame's camera.
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from multiply.progress import MultiplyError
from multiply.rendering.camera import Camera

__all__ = [
    "PersonMeshes",
    "SceneRecord",
    "find_gt_dir",
    "cameras_from_json",
    "load_cameras",
    "load_ground_truth_record",
    "load_record",
    "load_reconstruction_record",
    "read_image",
    "read_mask",
]


@dataclass
class PersonMeshes:
    """One person's posed surface: shared faces and colours, world vertices per stored frame."""

    faces: np.ndarray  # [Fc, 3] int
    vertices: np.ndarray  # [T, V, 3] world, row k is frame frame_ids[k]
    colors: np.ndarray | None  # [V, 3] uint8 shared, [T, V, 3] per stored frame, or None
    frame_ids: np.ndarray  # [T] int

    def __post_init__(self) -> None:
        self._row = {int(f): k for k, f in enumerate(self.frame_ids)}

    def has(self, frame: int) -> bool:
        return frame in self._row

    def at(self, frame: int) -> np.ndarray:
        """[V, 3] world vertices at source-video frame ``frame``."""
        return self.vertices[self._row[frame]]

    def colors_at(self, frame: int) -> np.ndarray | None:
        """[V, C] uint8 vertex colours at source-video frame ``frame`` (None if none or malformed)."""
        c = self.colors
        if c is None:
            return None
        if c.ndim == 3:
            c = c[self._row[frame]] if len(c) == len(self.frame_ids) else None
        return c if c is not None and c.ndim == 2 and len(c) == self.vertices.shape[1] else None

    @property
    def empty(self) -> bool:
        return len(self.faces) == 0 or self.vertices.shape[1] == 0


@dataclass
class SceneRecord:
    """People, bodies, meshes and masks of a ground truth or a reconstruction, per frame."""

    root: Path
    is_gt: bool
    person_ids: list[str]
    frame_ids: np.ndarray  # [T] source-video frame of each row of the per-frame arrays
    body_model: str  # "anny", "smpl", ...
    shape: np.ndarray | None  # [P, S]
    pose: np.ndarray | None  # [T, P, J, 3]
    translation: np.ndarray | None  # [T, P, 3]
    joints: np.ndarray | None  # [T, P, 21, 3] world (the body model's joints)
    keypoints: np.ndarray | None  # [T, P, 17, 3] world COCO-17
    meshes: list[PersonMeshes | None]  # per person; None where the person has no mesh file
    masks_dir: Path | None
    # Reconstructions: the rasterised meshes' instance ids (mesh_masks/), when the run wrote them.
    mesh_masks_dir: Path | None = None
    novel_dir: Path | None = None  # ground truth only: the sibling novel-camera directory
    # Reconstructions: their own cameras (cameras.json, keyed by frame id), or None (the gt's world).
    cameras: dict[int, Camera] | None = None
    # False when the ids are not the ground truth's (a raw-video run numbers its tracks itself).
    ids_from_gt: bool = True
    # Per frame (4x4) taking this record's world into the ground truth's; applied by the protocol.
    to_gt_world: dict[int, np.ndarray] | None = None
    _row: dict[int, int] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        self._row = {int(f): k for k, f in enumerate(self.frame_ids)}

    @property
    def num_people(self) -> int:
        return len(self.person_ids)

    def row(self, frame: int) -> int:
        return self._row[frame]

    def has_frame(self, frame: int) -> bool:
        return frame in self._row

    def mask(self, frame: int) -> np.ndarray | None:
        """Instance-id image (0 background, p + 1 person p) of ``frame``, or None if absent."""
        if self.masks_dir is None:
            return None
        return read_mask(self.masks_dir / f"{frame:04d}.png")


def read_mask(path: Path) -> np.ndarray | None:
    """An instance-id PNG as a 2D uint8 array (first channel of a colour PNG), None if missing."""
    if not path.is_file():
        return None
    ids = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if ids is None:
        raise MultiplyError("invalid_input", f"{path} is not a readable PNG")
    return ids if ids.ndim == 2 else ids[..., 0]


def read_image(path: Path) -> np.ndarray | None:
    """An RGB PNG as float ``H x W x 3`` in [0, 1], None if missing."""
    if not path.is_file():
        return None
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise MultiplyError("invalid_input", f"{path} is not a readable image")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB).astype(np.float64) / 255.0


def load_cameras(path: Path) -> list[Camera]:
    """``cameras.json`` (``{"frames": [{K, R, t[, width, height]}...], width, height}``)."""
    return cameras_from_json(json.loads(path.read_text()))


def cameras_from_json(data: dict) -> list[Camera]:
    """The cameras of a parsed ``cameras.json``."""
    width, height = data.get("width"), data.get("height")
    cams = []
    for c in data["frames"]:
        c = {"width": width, "height": height} | dict(c)
        cams.append(Camera.from_dict(c))
    return cams


def _is_gt(path: Path) -> bool:
    return (path / "body_params.npz").is_file() and (path / "cameras.json").is_file()


def find_gt_dir(path: Path) -> Path | None:
    """``path`` itself when it is a ground-truth directory, ``path/gt`` when that is, else None."""
    path = Path(path)
    if _is_gt(path):
        return path
    if _is_gt(path / "gt"):
        return path / "gt"
    return None


def _str_list(values) -> list[str]:
    return [str(v) for v in np.asarray(values).reshape(-1).tolist()]


def load_ground_truth_record(gt_dir: Path) -> SceneRecord:
    """Read a ``multiply synth`` ground truth (``gt_dir`` must pass :func:`find_gt_dir`)."""
    scene_path = gt_dir / "scene.json"
    scene = json.loads(scene_path.read_text()) if scene_path.is_file() else {}
    with np.load(gt_dir / "body_params.npz", allow_pickle=False) as z:
        params = {k: z[k] for k in z.files}
    pose = params["pose"]
    F, P = pose.shape[:2]
    ids = [str(p.get("id", i)) for i, p in enumerate(scene.get("people", []))]
    if len(ids) != P:
        ids = [str(p) for p in range(P)]
    joints = keypoints = None
    kp_path = gt_dir / "keypoints.npz"
    if kp_path.is_file():
        with np.load(kp_path, allow_pickle=False) as z:
            joints = z["joints3d"] if "joints3d" in z.files else None
            keypoints = z["coco3d"] if "coco3d" in z.files else None
    frame_ids = np.arange(F)
    meshes: list[PersonMeshes | None] = []
    for p in range(P):
        mpath = gt_dir / "meshes" / f"person_{p}.npz"
        if not mpath.is_file():
            meshes.append(None)
            continue
        with np.load(mpath, allow_pickle=False) as z:
            colors = z["colors"] if "colors" in z.files else None
            meshes.append(PersonMeshes(z["faces"].astype(np.int64), z["posed"], colors, frame_ids))
    novel = gt_dir.parent / "novel"
    body_model = str(params["body_model"]) if "body_model" in params else "anny"
    return SceneRecord(
        root=gt_dir, is_gt=True, person_ids=ids, frame_ids=frame_ids, body_model=body_model,
        shape=params.get("shape"), pose=pose, translation=params.get("translation"),
        joints=joints, keypoints=keypoints, meshes=meshes,
        masks_dir=gt_dir / "masks" if (gt_dir / "masks").is_dir() else None,
        novel_dir=novel if novel.is_dir() else None,
    )


def load_reconstruction_record(out_dir: Path) -> SceneRecord:
    """Read a ``multiply reconstruct`` output directory (it must hold ``poses.npz``)."""
    with np.load(out_dir / "poses.npz", allow_pickle=False) as z:
        poses = {k: z[k] for k in z.files}
    for key in ("frame_ids", "person_ids"):
        if key not in poses:
            raise MultiplyError("invalid_input", f"{out_dir}/poses.npz has no '{key}' array")
    ids = _str_list(poses["person_ids"])
    frame_ids = np.asarray(poses["frame_ids"], dtype=np.int64).reshape(-1)
    meshes: list[PersonMeshes | None] = []
    for pid in ids:
        mpath = out_dir / "people" / pid / "posed.npz"
        if not mpath.is_file():
            meshes.append(None)
            continue
        with np.load(mpath, allow_pickle=False) as z:
            fids = np.asarray(z["frame_ids"], dtype=np.int64) if "frame_ids" in z.files else frame_ids
            colors = z["colors"] if "colors" in z.files else None
            verts = z["vertices"]
            if verts.ndim == 2:  # a single frame stored flat
                verts = verts[None]
            meshes.append(PersonMeshes(z["faces"].astype(np.int64).reshape(-1, 3), verts, colors, fids))
    body_model = str(poses["body_model"]) if "body_model" in poses else "unknown"
    cameras = None
    if (out_dir / "cameras.json").is_file():
        data = json.loads((out_dir / "cameras.json").read_text())
        cams = cameras_from_json(data)
        cameras = dict(zip((int(f) for f in data.get("frame_ids", range(len(cams)))), cams, strict=True))
    ids_from_gt = True
    if (out_dir / "report.json").is_file():
        options = json.loads((out_dir / "report.json").read_text()).get("options")
        ids_from_gt = not (isinstance(options, dict) and options.get("init_from") is None)
    return SceneRecord(
        root=out_dir, is_gt=False, person_ids=ids, frame_ids=frame_ids, body_model=body_model,
        shape=poses.get("shape"), pose=poses.get("pose"), translation=poses.get("translation"),
        joints=poses.get("joints"), keypoints=poses.get("keypoints"), meshes=meshes,
        masks_dir=out_dir / "masks" if (out_dir / "masks").is_dir() else None,
        mesh_masks_dir=out_dir / "mesh_masks" if (out_dir / "mesh_masks").is_dir() else None,
        cameras=cameras, ids_from_gt=ids_from_gt,
    )


def load_record(path: Path, role: str) -> SceneRecord:
    """A reconstruction or a ground truth at ``path``; ``role`` names it in error messages.

    Raises ``MultiplyError('invalid_input')`` when ``path`` is neither (for ``role='ground
    truth'`` only a ground truth is accepted).
    """
    path = Path(path)
    if not path.is_dir():
        raise MultiplyError("invalid_input", f"{role} directory {path} does not exist")
    gt = find_gt_dir(path)
    try:
        if gt is not None:
            return load_ground_truth_record(gt)
        if role != "ground truth" and (path / "poses.npz").is_file():
            return load_reconstruction_record(path)
    except (KeyError, ValueError, OSError, zipfile.BadZipFile, json.JSONDecodeError) as exc:
        raise MultiplyError("invalid_input", f"{role} directory {path} is unreadable: {exc}") from exc
    if role == "ground truth":
        msg = f"{path} is not a ground-truth directory (no body_params.npz + cameras.json, here or in gt/)"
    else:
        msg = f"{path} is neither a reconstruction (no poses.npz) nor a ground truth (no body_params.npz)"
    raise MultiplyError("invalid_input", msg)
