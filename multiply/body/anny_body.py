"""Anny (PyPI ``anny``, Apache-2.0 code, CC0 MakeHuman data) as a :class:`BodyModel`.

Anny has 104 bones, including fingers, toes, eyes and twist bones. Reconstruction only needs
the body's large-scale articulation, so we drive 21 joints (pelvis, spine chain, neck, head,
collars, shoulders, elbows, wrists, hips, knees, ankles); every other bone follows its nearest
driven ancestor, and its skinning weights are merged into that joint. Shape is Anny's six main
phenotype parameters in [0, 1] (0.5 is the mean human); Anny's own phenotype -> blendshape
mapping is used, then rest vertices and joint heads are linear in the blendshape coefficients.

Anny's frame is Z-up, +X the body's left, -Y its front; units are metres. We keep that frame
as the body's rest frame; the root rotation carries the body into any world frame.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import Tensor

from multiply.body.base import BodyOutput
from multiply.body.lbs import add_translation, forward_kinematics, skin, tree_levels

# (our joint name, Anny bone, parent index in this table)
ANNY_JOINTS: tuple[tuple[str, str, int], ...] = (
    ("pelvis", "root", -1),
    ("left_hip", "upperleg01.L", 0),
    ("right_hip", "upperleg01.R", 0),
    ("spine1", "spine04", 0),
    ("left_knee", "lowerleg01.L", 1),
    ("right_knee", "lowerleg01.R", 2),
    ("spine2", "spine03", 3),
    ("left_ankle", "foot.L", 4),
    ("right_ankle", "foot.R", 5),
    ("spine3", "spine02", 6),
    ("chest", "spine01", 9),
    ("neck", "neck01", 10),
    ("left_collar", "clavicle.L", 10),
    ("right_collar", "clavicle.R", 10),
    ("head", "head", 11),
    ("left_shoulder", "upperarm01.L", 12),
    ("right_shoulder", "upperarm01.R", 13),
    ("left_elbow", "lowerarm01.L", 15),
    ("right_elbow", "lowerarm01.R", 16),
    ("left_wrist", "wrist.L", 17),
    ("right_wrist", "wrist.R", 18),
)
PHENOTYPES = ("gender", "age", "muscle", "weight", "height", "proportions")
# An average adult in Anny's phenotypes, the prior of fits that see no body shape: gender and
# build neutral, age 2/3 (Anny's "young" anchor, MakeHuman's 25-year-old; its 0.5 is halfway to
# "child", a 1.63 m teenager), height 0.375 for a 1.70 m stature (the adult mean; 0.5 at that
# age is 1.84 m). Measured with AnnyBody.rest: 1.626 m at all-0.5, 1.70 m here.
ADULT_PHENOTYPES = (0.5, 2.0 / 3.0, 0.5, 0.5, 0.375, 0.5)


@dataclass
class AnnyConfig:
    """How the Anny adapter is built."""

    cache_dir: Path | None = None  # ANNY_CACHE_DIR; None: the environment's or Anny's default
    hip_spread: float = 0.45  # rad, leg abduction of the canonical Da pose
    arm_drop: float = 0.0  # rad, extra arm rotation of the canonical pose (Anny rests in A-pose)
    dtype: torch.dtype = field(default=torch.float32)


def _load_anny(cache_dir: Path | None):
    """Import and build Anny; its first build writes a ~0.8 GB cache (about 90 s)."""
    if cache_dir is not None:
        os.environ["ANNY_CACHE_DIR"] = str(cache_dir)
    try:  # anny imports NVIDIA warp, whose start-up banner would pollute stdout (JSON output)
        import warp

        warp.config.quiet = True
    except ImportError:
        pass
    try:
        import anny
    except ImportError as exc:  # pragma: no cover - anny is a core dependency
        from multiply.progress import MultiplyError

        raise MultiplyError("missing_asset", "the anny package is not installed: pip install anny") from exc
    if cache_dir is not None:
        anny.paths.set_anny_cache_path(cache_dir)
    model = anny.Anny()
    return anny, model


class AnnyBody(torch.nn.Module):
    """Anny with a reduced 21-joint skeleton and world-aligned joint frames."""

    name = "anny"

    def __init__(self, config: AnnyConfig | None = None) -> None:
        super().__init__()
        self.config = config or AnnyConfig()
        anny, model = _load_anny(self.config.cache_dir)
        self._anny = [model]  # kept out of the module tree (float64, large); used for shape coeffs
        dt = self.config.dtype
        labels = list(model.bone_labels)
        bone_of = [labels.index(b) for _, b, _ in ANNY_JOINTS]
        driven = self._driven_map(labels, list(model.bone_parents), bone_of)
        self.joint_names = tuple(n for n, _, _ in ANNY_JOINTS)
        self._parents = [p for _, _, p in ANNY_JOINTS]
        self._levels = tree_levels(self._parents)
        self.register_buffer("parents", torch.tensor(self._parents, dtype=torch.int64), persistent=False)
        self.register_buffer("faces", model.get_triangular_faces().long(), persistent=False)
        self.register_buffer("template", model.template_vertices.to(dt), persistent=False)
        self.register_buffer("blendshapes", model.blendshapes.to(dt).flatten(1), persistent=False)
        self.register_buffer("template_joints", model.template_bone_heads[bone_of].to(dt), persistent=False)
        self.register_buffer(
            "joint_blendshapes", model.bone_heads_blendshapes[:, bone_of].to(dt).flatten(1), persistent=False
        )
        self.register_buffer("skinning_weights", self._merged_weights(model, driven).to(dt), persistent=False)
        kp = anny.KeypointsRegressor.coco(model)
        self.register_buffer("keypoint_regressor", kp.regression_weights[:17].to(dt), persistent=False)
        self.shape_dim = len(PHENOTYPES)

    @staticmethod
    def _driven_map(labels: list[str], parents: list[int], bone_of: list[int]) -> list[int]:
        """For each Anny bone, the index of the driven joint it follows (itself or an ancestor)."""
        joint_of_bone = {b: j for j, b in enumerate(bone_of)}
        out = []
        for bone in range(len(labels)):
            b = bone
            while b not in joint_of_bone:
                b = parents[b]
            out.append(joint_of_bone[b])
        return out

    def _merged_weights(self, model, driven: list[int]) -> Tensor:
        """Sparse Anny weights [V, 9] over 104 bones -> dense [V, J] over the driven joints."""
        idx = model.vertex_bone_indices.long()
        w = model.vertex_bone_weights.double()
        joint_idx = torch.tensor(driven, dtype=torch.int64)[idx]
        dense = torch.zeros(idx.shape[0], len(ANNY_JOINTS), dtype=torch.float64)
        dense.scatter_add_(1, joint_idx, w)
        return dense / dense.sum(1, keepdim=True)

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    def default_shape(self, batch: int = 1) -> Tensor:
        return torch.full((batch, self.shape_dim), 0.5, dtype=self.template.dtype, device=self.template.device)

    def blend_coefficients(self, shape: Tensor) -> Tensor:
        """Phenotypes [B, 6] -> Anny blendshape coefficients [B, N] (differentiable)."""
        model = self._anny[0]
        if model.device != shape.device:
            model.to(shape.device)
        ph = shape.clamp(0.0, 1.0).to(model.dtype)
        kwargs = {name: ph[:, i] for i, name in enumerate(PHENOTYPES)}
        return model.get_phenotype_blendshape_coefficients(**kwargs).to(shape.dtype)

    def rest(self, shape: Tensor) -> tuple[Tensor, Tensor]:
        c = self.blend_coefficients(shape)
        B = shape.shape[0]
        verts = self.template + (c @ self.blendshapes).reshape(B, -1, 3)
        joints = self.template_joints + (c @ self.joint_blendshapes).reshape(B, -1, 3)
        return verts, joints

    def forward(self, shape: Tensor, pose: Tensor, translation: Tensor) -> BodyOutput:
        verts, joints = self.rest(shape)
        posed_joints, A = forward_kinematics(joints, pose, self._parents, self._levels)
        A = add_translation(A, translation)
        posed = skin(verts, self.skinning_weights, A)
        keypoints = torch.einsum("kv,bvc->bkc", self.keypoint_regressor, posed)
        return BodyOutput(posed, posed_joints + translation[:, None], A, keypoints)

    def canonical_pose(self) -> Tensor:
        """Da pose: legs abducted by ``hip_spread`` about the front axis; arms stay in A-pose."""
        pose = torch.zeros(self.num_joints, 3, dtype=self.template.dtype, device=self.template.device)
        s = self.config.hip_spread / 2.0
        # Rotation about the body's -Y (front) axis moves the left (+X) foot outwards for s > 0.
        pose[self.joint_names.index("left_hip"), 1] = -s
        pose[self.joint_names.index("right_hip"), 1] = s
        if self.config.arm_drop:
            pose[self.joint_names.index("left_shoulder"), 1] = -self.config.arm_drop
            pose[self.joint_names.index("right_shoulder"), 1] = self.config.arm_drop
        return pose
