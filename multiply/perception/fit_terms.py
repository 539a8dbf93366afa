"""Pieces of the body fit: a fast keypoint-only body, robust rotations, and the loss terms.

:class:`KeypointModel` gives a body model's COCO-17 keypoints without skinning the whole mesh:
keypoints are a fixed linear regression of the skinned vertices, and skinning is linear in the
per-joint transforms, so ``kp_k = sum_j A_j @ M_kj`` with ``M_kj = sum_v r_kv w_vj [x_v; 1]``
computed once per shape from the few vertices the regressor uses. For Anny this is exact
(Anny has no pose-dependent blendshapes); for a model with pose blendshapes (SMPL) it leaves
them out, which is fine for an initial fit.
"""

from __future__ import annotations

import torch
from torch import Tensor

from multiply.body.base import COCO17
from multiply.body.lbs import keypoint_moments, regressor_moments, tree_levels
from multiply.body.rotations import axis_angle_to_matrix

LEFT_ANKLE, RIGHT_ANKLE = COCO17.index("left_ankle"), COCO17.index("right_ankle")
LEFT_HIP, RIGHT_HIP = COCO17.index("left_hip"), COCO17.index("right_hip")


class KeypointModel:
    """COCO-17 keypoints of a body model for batches of (shape, pose, translation).

    Shape enters through per-shape moments ``M`` [P, 17, J, 3] and rest joints [P, J, 3]; pose
    through per-joint rotation matrices [..., P, J, 3, 3] that broadcast over leading axes
    (frames, orientation hypotheses), so the moments are never copied per frame.
    """

    def __init__(self, body) -> None:
        self.body = body
        self.support, self.rw = regressor_moments(body.keypoint_regressor.float(), body.skinning_weights.float())  # [S], [17, S, J]
        self.rw_sum = self.rw.sum(1)  # [17, J]
        self.parents = [int(p) for p in body.parents.tolist()]
        self.levels = tree_levels(self.parents)

    def shape_terms(self, shape: Tensor) -> tuple[Tensor, Tensor]:
        """Per-shape keypoint moments ``M`` [P, 17, J, 3] and rest joints [P, J, 3]."""
        verts, joints = self.body.rest(shape)
        return keypoint_moments(self.rw, verts[:, self.support]), joints

    def keypoints(self, M: Tensor, joints: Tensor, rot: Tensor, translation: Tensor) -> Tensor:
        """Keypoints [..., P, 17, 3] from ``M`` [P, 17, J, 3], ``joints`` [P, J, 3], rotations
        [..., P, J, 3, 3] and translations [..., P, 3]."""
        R, t = fk_from_matrices(joints, rot, self.parents, self.levels)  # [..., J, 3, 3], [..., J, 3]
        J = R.shape[-3]
        R_flat = R.permute(*range(R.ndim - 3), -2, -3, -1).reshape(*R.shape[:-3], 3, J * 3)
        M_flat = M.permute(0, 2, 3, 1).reshape(M.shape[0], J * 3, 17)
        lin = R_flat @ M_flat  # [..., P, 3, 17]
        lin = lin + t.transpose(-1, -2) @ self.rw_sum.to(M).T
        return lin.transpose(-1, -2) + translation[..., None, :]


class LinearisedShape:
    """Shape terms linearised around a shape (finite differences, refreshed on request).

    The body's shape -> rest mapping (Anny: phenotypes -> blendshape weights -> vertices) is
    costly to evaluate every step and close to linear near a given shape, so the fit uses
    ``M(s) ~ M(s0) + dM/ds (s - s0)`` and re-linearises every few dozen steps.
    """

    def __init__(self, model: KeypointModel, eps: float = 0.01) -> None:
        self.model, self.eps = model, eps
        self.base: Tensor | None = None

    @torch.no_grad()
    def relinearise(self, shape: Tensor) -> None:
        P, S = shape.shape
        step = torch.where(shape + self.eps <= 1.0, self.eps, -self.eps)  # stay inside [0, 1]
        shifted = shape[:, None, :] + torch.diag_embed(step)  # [P, S, S]
        M, joints = self.model.shape_terms(torch.cat([shape, shifted.reshape(P * S, S)]))
        self.base = shape.clone()
        self.M0, self.j0 = M[:P], joints[:P]
        self.dM = (M[P:].reshape(P, S, *M.shape[1:]) - self.M0[:, None]) / step[..., None, None, None]
        self.dj = (joints[P:].reshape(P, S, *joints.shape[1:]) - self.j0[:, None]) / step[..., None, None]

    def __call__(self, shape: Tensor) -> tuple[Tensor, Tensor]:
        """(M [P, 17, J, 3], joints [P, J, 3]) at ``shape`` [P, S]."""
        if self.base is None:
            self.relinearise(shape.detach())
        d = shape - self.base
        M = self.M0 + torch.einsum("ps,ps...->p...", d, self.dM)
        return M, self.j0 + torch.einsum("ps,ps...->p...", d, self.dj)


def fk_from_matrices(joints: Tensor, rot: Tensor, parents: list[int], levels) -> tuple[Tensor, Tensor]:
    """Skinning transforms as (R [..., J, 3, 3], t [..., J, 3]) from rest joints [..., J, 3] and
    per-joint rotation matrices [..., J, 3, 3], level by level of the tree (the kinematics of
    :func:`multiply.body.lbs.forward_kinematics`, which takes axis-angle)."""
    lead = torch.broadcast_shapes(joints.shape[:-2], rot.shape[:-3])
    J = len(parents)
    has_parent = torch.tensor([p >= 0 for p in parents], dtype=joints.dtype, device=joints.device)
    offsets = joints - joints[..., [max(p, 0) for p in parents], :] * has_parent[:, None]
    G_R = [None] * J
    G_t = [None] * J
    for level in levels:
        idx = torch.tensor(level, device=joints.device)
        r, o = rot[..., idx, :, :], offsets[..., idx, :]
        if parents[level[0]] < 0:
            R_l, t_l = r.expand(*lead, len(level), 3, 3), o.expand(*lead, len(level), 3)
        else:
            pR = torch.stack([G_R[parents[j]] for j in level], -3)
            pt = torch.stack([G_t[parents[j]] for j in level], -2)
            R_l = pR @ r
            t_l = pt + (pR @ o[..., None])[..., 0]
        for k, j in enumerate(level):
            G_R[j], G_t[j] = R_l[..., k, :, :], t_l[..., k, :]
    R = torch.stack(G_R, -3)
    t = torch.stack(G_t, -2) - (R @ joints[..., None])[..., 0]
    return R, t


def matrix_to_axis_angle(R: Tensor) -> Tensor:
    """[..., 3, 3] -> [..., 3] axis-angle via a unit quaternion (stable at every angle, pi too)."""
    m = R
    tr = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    cands = torch.stack([
        torch.stack([1 + tr, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1),
        torch.stack([m[..., 2, 1] - m[..., 1, 2], 1 + m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2], m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0]], -1),
        torch.stack([m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0], 1 - m[..., 0, 0] + m[..., 1, 1] - m[..., 2, 2], m[..., 1, 2] + m[..., 2, 1]], -1),
        torch.stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1], 1 - m[..., 0, 0] - m[..., 1, 1] + m[..., 2, 2]], -1),
    ], -2)  # fmt: skip  # each row is 4 * q_i * q (for the i-th largest component)
    diag = torch.stack([1 + tr, 1 + m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2],
                        1 - m[..., 0, 0] + m[..., 1, 1] - m[..., 2, 2], 1 - m[..., 0, 0] - m[..., 1, 1] + m[..., 2, 2]], -1)
    best = diag.argmax(-1)
    q = torch.gather(cands, -2, best[..., None, None].expand(*best.shape, 1, 4))[..., 0, :]
    q = q / q.norm(dim=-1, keepdim=True)
    q = q * torch.where(q[..., :1] < 0, -1.0, 1.0)  # w >= 0: angle in [0, pi]
    vec, w = q[..., 1:], q[..., 0]
    s = vec.norm(dim=-1)
    angle = 2 * torch.atan2(s, w)
    scale = torch.where(s > 1e-8, angle / s.clamp_min(1e-8), 2.0 / w.clamp_min(1e-8))
    return vec * scale[..., None]


def gmof(residual_sq: Tensor, rho: float) -> Tensor:
    """Geman-McClure robust penalty of squared residuals: rho^2 r^2 / (r^2 + rho^2)."""
    return rho**2 * residual_sq / (residual_sq + rho**2)


def project(points: Tensor, K: Tensor) -> Tensor:
    """[..., N, 3] camera points -> [..., N, 2] pixels (depth clamped to 5 cm)."""
    z = points[..., 2:3].clamp_min(0.05)
    return (points[..., :2] / z) * torch.stack([K[0, 0], K[1, 1]]) + torch.stack([K[0, 2], K[1, 2]])


def reprojection(kp3d: Tensor, target: Tensor, K: Tensor, rho: float, unit: float) -> Tensor:
    """Per-body robust 2D error [...]: conf-weighted mean of GMoF(|proj - x| / unit) in
    ``unit``-scaled pixels (``target`` [..., 17, 3] = x, y, confidence)."""
    err = ((project(kp3d, K) - target[..., :2]) / unit).pow(2).sum(-1)
    w = target[..., 2]
    return (gmof(err, rho) * w).sum(-1) / w.sum(-1).clamp_min(1e-6)


def flexion_axes(joints: Tensor, names: tuple[str, ...]) -> dict[int, Tensor]:
    """Hinge axes (in the rest frame) of knees and elbows from one rest skeleton [J, 3]:
    the shin flexes backwards (+Y in Anny's frame, body front is -Y), the forearm forwards."""
    pairs = {"left_knee": ("left_ankle", 1.0), "right_knee": ("right_ankle", 1.0),
             "left_elbow": ("left_wrist", -1.0), "right_elbow": ("right_wrist", -1.0)}  # fmt: skip
    out = {}
    for joint, (child, sign) in pairs.items():
        if joint in names and child in names:
            j, c = names.index(joint), names.index(child)
            d = joints[c] - joints[j]
            d = d / d.norm()
            towards = torch.tensor([0.0, sign, 0.0], dtype=joints.dtype, device=joints.device)
            a = torch.linalg.cross(d, towards)
            out[j] = a / a.norm()
    return out


def joint_limit_penalty(pose: Tensor, axes: dict[int, Tensor], twist_weight: float = 0.5) -> Tensor:
    """Per-body penalty [...] on hinge joints: bending backwards, and rotation off the hinge."""
    total = pose.new_zeros(pose.shape[:-2])
    for j, a in axes.items():
        theta = pose[..., j, :]
        flex = (theta * a).sum(-1)
        off = theta - flex[..., None] * a
        total = total + torch.relu(-flex).pow(2) + twist_weight * off.pow(2).sum(-1)
    return total


def trunk_tilt(kp3d: Tensor, rho: float, knee_scale: float) -> Tensor:
    """Robust squared angle [...] between the trunk (hip centre -> shoulder centre) and the leg
    axis (ankle centre -> hip centre) of COCO-17 keypoints [..., 17, 3].

    Geman-McClure of 2 (1 - cos), about the squared angle in radians: small tilts cost their
    square, large ones at most ``rho``^2. The leg axis is the reference only (no gradient), and
    it is only a reference for straight legs: the term is weighted by exp(-(bend / knee_scale)^2)
    of the mean knee bend, so a crouching or sitting person is not pulled upright.
    """
    hips = kp3d[..., [11, 12], :].mean(-2)
    trunk = kp3d[..., [5, 6], :].mean(-2) - hips
    legs = (hips - kp3d[..., [15, 16], :].mean(-2)).detach()
    cos = (trunk * legs).sum(-1) / (trunk.norm(dim=-1) * legs.norm(dim=-1)).clamp_min(1e-9)
    with torch.no_grad():
        thigh = kp3d[..., [13, 14], :] - kp3d[..., [11, 12], :]
        shin = kp3d[..., [15, 16], :] - kp3d[..., [13, 14], :]
        c = (thigh * shin).sum(-1) / (thigh.norm(dim=-1) * shin.norm(dim=-1)).clamp_min(1e-9)
        bend = torch.acos(c.clamp(-1.0, 1.0)).mean(-1)
        straight = torch.exp(-((bend / knee_scale) ** 2))
    return straight * gmof(2 * (1 - cos), rho)


def rotation_stack(root: Tensor, body_pose: Tensor) -> Tensor:
    """Root rotation matrices [..., 3, 3] + body axis-angle [..., J-1, 3] -> [..., J, 3, 3]."""
    return torch.cat([root[..., None, :, :], axis_angle_to_matrix(body_pose)], dim=-3)


def lowest_ankle_height(kp3d: Tensor, conf: Tensor, normal: Tensor, offset: Tensor, threshold: float) -> tuple[Tensor, Tensor]:
    """Height above the plane ``n . x + d = 0`` of the lower confident ankle [...], and a mask."""
    n = normal / normal.norm()
    ankles = kp3d[..., [LEFT_ANKLE, RIGHT_ANKLE], :]
    h = (ankles * n).sum(-1) + offset
    ok = conf[..., [LEFT_ANKLE, RIGHT_ANKLE]] >= threshold
    h = torch.where(ok, h, torch.full_like(h, 1e3))
    low = h.min(-1).values
    return torch.where(ok.any(-1), low, torch.zeros_like(low)), ok.any(-1)
