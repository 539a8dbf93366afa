"""Initial body fits from tracked 2D keypoints (the paper's preprocessing), in the camera frame.

Per track: one body shape for the clip, a pose and a translation per frame, found by Adam on
the robust reprojection of the body model's COCO-17 keypoints (Geman-McClure, ``rho`` = 100 px
at a 1000-px long side, as in the official preprocessing), a pose prior (L2 to the rest pose
and hinge limits on knees and elbows), a shape prior (towards an average adult), temporal
smoothness, and a shared ground plane that the lower ankle of every person rests on. All
frames and people are one batch.

0. Camera pitch from the world landmarks (:func:`landmark_pitch`): the vertical that the
   orientation hypotheses and the ground plane start from.
1. Depth from scale: each person's distance starts at ``focal * bone length / pixel length``
   from the confident limb and torso segments of the prior's body; x, y put the hips under
   the detected hips.
2. Orientation hypotheses: the body's up (+Z) goes to the camera's up (-Y) tilted by the pitch
   and its front (-Y) towards the camera (-Z), turned about that vertical by 0, 90, 180, 270
   degrees; a short fit of root rotation and translation scores each, and a per-person
   Viterbi pass picks one per frame with a penalty for switching.
3. Joint refinement of everything for ``iterations`` steps.

The world frame is the camera frame (``R = I``, ``t = 0``); a camera with another pose gets
its bodies moved into its world frame at the end.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from multiply.body.anny_body import ADULT_PHENOTYPES
from multiply.body.rotations import axis_angle_to_matrix
from multiply.perception import fit_terms as T
from multiply.rendering.camera import Camera
from multiply.training.bodies import BodyInit

SEGMENTS = ((5, 6), (11, 12), (5, 11), (6, 12), (11, 13), (12, 14), (13, 15), (14, 16), (5, 7), (6, 8), (7, 9), (8, 10))


@dataclass
class FitConfig:
    """Weights and schedule of the body fit."""

    global_iterations: int = 40  # stage 2: root rotation + translation per orientation hypothesis
    iterations: int = 200  # stage 3: everything
    lr: float = 0.03  # Adam learning rate (radians, metres, shape logits)
    threads: int = 1  # torch CPU threads while fitting (restored afterwards)
    relinearise_every: int = 50  # steps between re-linearisations of the shape -> body map
    rho: float = 100.0  # Geman-McClure scale in pixels of a 1000-pixel long side
    keypoint_threshold: float = 0.3  # keypoints below this confidence are ignored
    hypotheses: int = 4  # orientation hypotheses about the vertical axis
    switch_penalty: float = 2.0  # Viterbi cost of changing hypothesis between frames
    w_pose: float = 0.02  # L2 of the body pose (not the root)
    w_limits: float = 0.5  # hinge limits of knees and elbows
    w_shape: float = 0.5  # L2 of shape - shape_mean (phenotypes)
    # The shape prior's mean and the fit's start (a body model with another shape size uses its
    # default shape). Anny's all-0.5 default is a 1.63 m teenager; with it as the prior every
    # fitted adult came out short, and so too near: on the synthetic scenes (1.68-1.79 m people)
    # 2-7 % short and 1-5 % near.
    shape_mean: tuple[float, ...] = ADULT_PHENOTYPES
    w_temporal_pose: float = 2.0  # squared pose change between frames (radians)
    w_temporal_translation: float = 50.0  # squared translation change between frames (metres)
    w_ground: float = 2.0  # lower ankle on the shared ground plane (robust, metres)
    ground_scale: float = 0.1  # metres; scale of the robust ground penalty
    w_ground_roll: float = 10.0  # keeps the ground normal in the camera's y-z plane (no roll)
    # The camera's pitch from BlazePose's world landmarks (camera-aligned axes): the median
    # over people of each person's median hip-centre-above-ankle-centre direction. It starts the
    # ground normal and tilts the orientation hypotheses' up. On the synthetic scenes (camera
    # 6-7 degrees down) it reads 5-8 degrees; a level start had left the normal 7 degrees off,
    # which put the people on a wrong floor and so at wrong depths.
    pitch_from_landmarks: bool = True
    max_pitch: float = 0.5  # radians; a reading beyond this is clipped
    # BlazePose's 3D world landmarks (hip-centred, camera-aligned axes): 1 - cos between the
    # body's and the landmarks' bone directions (and, in the orientation stage, the torso's
    # facing). 2D keypoints cannot tell an arm reaching forward from one reaching back. On the
    # synthetic 2p hug (256 px, true focal, people read one at a time in contact) the arms
    # around the other person were fitted reaching back: root-relative MPJPE 90 / 150 mm at 0,
    # 88 / 84 mm at 0.3 (wrists 280-470 mm off, mostly in depth, at 0). On the 2p wave it is
    # neutral at 0.3 (54 / 61 -> 54 / 60 mm) and mixed above (1.0: 66 / 59; 3.0: 64 / 46).
    w_bones_3d: float = 0.3
    # A standing or walking person's trunk (hip centre -> shoulder centre) is nearly parallel to
    # their leg axis (ankle centre -> hip centre); `fit_terms.trunk_tilt`. From BlazePose's 2D
    # keypoints the fit leaned the trunks 12-17 degrees in depth (truth: within 3 degrees;
    # the hips flex to keep the legs on their keypoints). Measured on the synthetic 2p wave
    # (512 px, true focal): root-relative MPJPE 68 / 118 -> 54 / 61 mm; end to end V-IoU
    # 0.200 -> 0.287, centroid-aligned 0.403 -> 0.530. Robust (Geman-McClure), and faded by
    # knee bend, so people crouching, sitting or bending over keep their pose. It trusts the
    # legs: where they are fitted wrong the trunk follows them (docs/perception.md).
    w_upright: float = 7.5
    upright_scale: float = 0.2  # radians (11 degrees)
    upright_knee_scale: float = 0.3  # radians; the term fades as the mean knee bend exceeds this


@dataclass
class BodyFit:
    """The fitted bodies and how well they explain the keypoints."""

    init: BodyInit  # shape [P, S], pose [F, P, J, 3], translation [F, P, 3] (camera's world frame)
    keypoints_2d: np.ndarray  # [F, P, 17, 2] projected body keypoints
    reprojection_px: np.ndarray  # [F, P] mean pixel error over confident keypoints (nan: none)
    ground: np.ndarray  # [4] plane (n, d) in camera coordinates, n . x + d = 0, n pointing up
    K: np.ndarray  # [3, 3]


def base_rotation() -> Tensor:
    """Body frame (Z up, -Y front) -> camera frame (-Y up, body front towards the camera)."""
    return torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def pitch_rotation(pitch: float) -> Tensor:
    """Rotation about the camera's x axis taking camera-up (0, -1, 0) to
    ``(0, -cos pitch, -sin pitch)``: the up of a camera looking ``pitch`` radians down."""
    c, s = math.cos(pitch), math.sin(pitch)
    return torch.tensor([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def hypothesis_rotations(count: int, pitch: float = 0.0) -> Tensor:
    """[H, 3, 3] base rotation turned about the vertical by 2 pi k / H; the vertical is the
    camera's, tilted by ``pitch`` (radians, camera looking down)."""
    out = []
    for k in range(count):
        a = 2 * math.pi * k / count
        c, s = math.cos(a), math.sin(a)
        Ry = torch.tensor([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
        out.append(pitch_rotation(pitch) @ Ry @ base_rotation())
    return torch.stack(out)


def landmark_pitch(world: np.ndarray, conf: np.ndarray, threshold: float) -> float | None:
    """Camera pitch (radians, positive looking down) from world landmarks [F, P, 17, 3] (COCO
    order, camera-aligned axes) and keypoint confidences [F, P, 17]: per person the median
    direction of the hip centre above the ankle centre, then the median over people (robust to
    one person sitting or lying). None without a confident sighting."""
    legs = [T.LEFT_ANKLE, T.RIGHT_ANKLE, T.LEFT_HIP, T.RIGHT_HIP]
    v = world[..., legs[2:], :].mean(-2) - world[..., legs[:2], :].mean(-2)  # [F, P, 3]
    ok = (conf[..., legs] >= threshold).all(-1) & (np.abs(world[..., legs, :]).sum((-1, -2)) > 0)
    angle = np.arctan2(-v[..., 2], -v[..., 1])
    per = [float(np.median(angle[:, p][ok[:, p]])) for p in range(world.shape[1]) if ok[:, p].any()]
    return float(np.median(per)) if per else None


def initial_depth(target: Tensor, rest_kp: Tensor, focal: float, threshold: float) -> Tensor:
    """Depth [F, P] from confident segment lengths (2nd largest pixel/metre ratio), filled
    along time where unknown and median-filtered over 5 frames."""
    F, P = target.shape[:2]
    ratios = []
    for a, b in SEGMENTS:
        ok = (target[..., a, 2] >= threshold) & (target[..., b, 2] >= threshold)
        px = (target[..., a, :2] - target[..., b, :2]).norm(dim=-1)
        m = (rest_kp[..., a, :] - rest_kp[..., b, :]).norm(dim=-1)
        ratios.append(torch.where(ok, px / m.clamp_min(1e-3), torch.full_like(px, float("nan"))))
    r = torch.stack(ratios, -1).nan_to_num(-1.0).sort(-1, descending=True).values
    count = (r > 0).sum(-1)
    scale = torch.where(count >= 3, r[..., 1], r[..., 0])
    depth = np.where(scale.numpy() > 0, focal / np.maximum(scale.numpy(), 1e-6), np.nan)
    for p in range(P):
        d = depth[:, p]
        valid = np.nonzero(~np.isnan(d))[0]
        if len(valid) == 0:
            depth[:, p] = 4.0
            continue
        d = np.interp(np.arange(F), valid, d[valid])
        depth[:, p] = [np.median(d[max(0, f - 2): f + 3]) for f in range(F)]
    return torch.from_numpy(depth).float()


def hip_centre(target: Tensor, fallback: Tensor) -> Tensor:
    """[F, P, 2] pixel hip centre: the hips where confident, else the mean of confident points."""
    w = target[..., 2:3]
    mean = (target[..., :2] * w).sum(-2) / w.sum(-2).clamp_min(1e-6)
    hips = target[..., [11, 12], :]
    ok = (hips[..., 2] > 0).all(-1, keepdim=True)
    centre = torch.where(ok, hips[..., :2].mean(-2), mean)
    return torch.where(w.sum(-2) > 0, centre, fallback)


def viterbi(cost: np.ndarray, switch: float) -> np.ndarray:
    """Per-frame state [F] minimising sum of cost [F, H] plus ``switch`` per change."""
    F, H = cost.shape
    acc, back = cost[0].copy(), np.zeros((F, H), int)
    for f in range(1, F):
        trans = acc[:, None] + switch * (1 - np.eye(H))
        back[f] = trans.argmin(0)
        acc = trans.min(0) + cost[f]
    states = np.zeros(F, int)
    states[-1] = acc.argmin()
    for f in range(F - 1, 0, -1):
        states[f - 1] = back[f, states[f]]
    return states


# COCO-17 bones whose 3D direction the world landmarks constrain: limbs, shoulders, hips, and
# the torso (hip centre -> shoulder centre, written with the pseudo-indices 17 and 18).
BONES_3D = ((5, 7), (7, 9), (6, 8), (8, 10), (11, 13), (13, 15), (12, 14), (14, 16), (5, 6), (11, 12), (17, 18))
_BONE_FROM, _BONE_TO = (torch.tensor(i) for i in zip(*BONES_3D, strict=True))
TORSO_BONES = (8, 9, 10)  # shoulders, hips, hip centre -> shoulder centre: the body's facing
TORSO_WEIGHT = 10.0  # per unit of (1 - cos), against the hypothesis' reprojection cost


def _with_centres(x: Tensor) -> Tensor:
    """[..., 17, C] -> [..., 19, C]: appends the hip centre (17) and the shoulder centre (18)."""
    return torch.cat([x, x[..., [11, 12], :].mean(-2, keepdim=True), x[..., [5, 6], :].mean(-2, keepdim=True)], -2)


def bone_directions(points: Tensor) -> Tensor:
    """Unit directions [..., B, 3] of BONES_3D for COCO points [..., 17, 3]."""
    x = _with_centres(points)
    d = x[..., _BONE_TO, :] - x[..., _BONE_FROM, :]
    return d / d.norm(dim=-1, keepdim=True).clamp_min(1e-6)


def prior_shape(body, cfg: FitConfig) -> tuple[Tensor, Tensor]:
    """The shape prior's mean [S] (in the fit's sigmoid space) and the shape [S] the stages
    start from: ``cfg.shape_mean`` for both where it fits the body model's shape size, else 0.5
    and the model's default shape."""
    if cfg.shape_mean is not None and len(cfg.shape_mean) == body.shape_dim:
        mean = torch.tensor(cfg.shape_mean, dtype=torch.float32)
        return mean, mean
    return torch.full((body.shape_dim,), 0.5), body.default_shape(1).float()[0]


class _Problem:
    """Data shared by the stages: targets, camera, the keypoint model and its shape terms."""

    def __init__(self, keypoints: np.ndarray, K: Tensor, size: tuple[int, int], body, cfg: FitConfig,
                 world: np.ndarray | None = None) -> None:
        target = torch.as_tensor(keypoints, dtype=torch.float32).clone()
        target[..., 2] = torch.where(target[..., 2] >= cfg.keypoint_threshold, target[..., 2], torch.zeros(()))
        self.target, self.K, self.cfg = target, K.float(), cfg
        self.unit = max(size) / 1000.0
        self.model = T.KeypointModel(body)
        self.names = tuple(body.joint_names)
        self.F, self.P = target.shape[:2]
        self.J = len(self.names)
        self.shape_mean, start = prior_shape(body, cfg)
        shape0 = start.expand(self.P, -1)
        self.M0, self.joints0 = (x.detach() for x in self.model.shape_terms(shape0))
        self.axes = T.flexion_axes(self.joints0[0], self.names)
        self.shape_terms = T.LinearisedShape(self.model)
        self.bones = self.bone_weights = None
        if world is not None and cfg.w_bones_3d > 0:  # [F, P, 17, 3] COCO world landmarks
            w = torch.as_tensor(world, dtype=torch.float32)
            seen = (w.abs().sum(-1) > 0).float() * (target[..., 2] > 0).float()  # observed and confident
            seen = _with_centres(seen[..., None])[..., 0]
            self.bones = bone_directions(w)
            self.bone_weights = seen[..., _BONE_FROM] * seen[..., _BONE_TO]  # [F, P, B]
        self.pitch = 0.0  # radians, camera looking down; the ground normal's and hypotheses' start
        if world is not None and cfg.pitch_from_landmarks:
            xy = target[..., :2].numpy()  # hips and ankles cut off by the frame are guesses
            inside = (xy >= 0).all(-1) & (xy[..., 0] < size[1]) & (xy[..., 1] < size[0])
            pitch = landmark_pitch(np.asarray(world), np.where(inside, target[..., 2].numpy(), 0.0), cfg.keypoint_threshold)
            self.pitch = float(np.clip(pitch, -cfg.max_pitch, cfg.max_pitch)) if pitch is not None else 0.0

    def keypoints(self, M: Tensor, joints: Tensor, rot: Tensor, transl: Tensor) -> Tensor:
        """Keypoints [..., F, P, 17, 3] for rotations [..., F, P, J, 3, 3] (shape terms per P)."""
        return self.model.keypoints(M, joints, rot, transl)

    def reprojection(self, kp: Tensor) -> Tensor:
        return T.reprojection(kp, self.target, self.K, self.cfg.rho, self.unit) / 100.0


def _translation_for(prob: _Problem, R: Tensor, depth: Tensor) -> Tensor:
    """Translations [..., F, P, 3] putting the rest body's hips (root rotation ``R``) at the
    detected hip centre, ``depth`` [F, P] metres away."""
    lead = R.shape[:-2]
    rot = torch.cat([R[..., None, :, :], torch.eye(3).expand(*lead, prob.J - 1, 3, 3)], -3)
    kp0 = prob.keypoints(prob.M0, prob.joints0, rot, torch.zeros(*lead, 3))
    hips = kp0[..., [11, 12], :].mean(-2)
    K = prob.K
    centre = torch.stack([K[0, 2], K[1, 2]]).expand(prob.F, prob.P, 2)
    px = hip_centre(prob.target, centre)
    xy = (px - centre) / torch.stack([K[0, 0], K[1, 1]]) * depth[..., None]
    return torch.cat([xy, depth[..., None]], -1) - hips


def _global_stage(prob: _Problem, depth: Tensor) -> tuple[Tensor, Tensor]:
    """Best root rotation [F, P, 3, 3] and translation [F, P, 3] over orientation hypotheses."""
    cfg, H = prob.cfg, prob.cfg.hypotheses
    Rh = hypothesis_rotations(H, prob.pitch)[:, None, None].expand(H, prob.F, prob.P, 3, 3)
    t = _translation_for(prob, Rh, depth).detach().requires_grad_(True)
    delta = torch.zeros(H, prob.F, prob.P, 3, requires_grad=True)
    body_pose = torch.zeros(H, prob.F, prob.P, prob.J - 1, 3)
    opt = torch.optim.Adam([t, delta], lr=cfg.lr)
    for _ in range(cfg.global_iterations):
        opt.zero_grad()
        R = Rh @ axis_angle_to_matrix(delta)
        rep = prob.reprojection(prob.keypoints(prob.M0, prob.joints0, T.rotation_stack(R, body_pose), t))
        loss = rep.sum() + cfg.w_temporal_translation * (t[:, 1:] - t[:, :-1]).pow(2).sum()
        loss.backward()
        opt.step()
    with torch.no_grad():
        R = Rh @ axis_angle_to_matrix(delta)
        kp = prob.keypoints(prob.M0, prob.joints0, T.rotation_stack(R, body_pose), t)
        rep = prob.reprojection(kp)
        if prob.bones is not None:  # the torso's 3D facing separates hypotheses 2D cannot
            torso = list(TORSO_BONES)
            cos = (bone_directions(kp)[..., torso, :] * prob.bones[..., torso, :]).sum(-1)
            rep = rep + TORSO_WEIGHT * cfg.w_bones_3d * ((1 - cos) * prob.bone_weights[..., torso]).sum(-1)
    choice = np.stack([viterbi(rep[:, :, p].T.numpy(), cfg.switch_penalty) for p in range(prob.P)], 1)
    idx = torch.from_numpy(choice)[None, ..., None]
    R_sel = torch.gather(R, 0, idx[..., None].expand(1, prob.F, prob.P, 3, 3))[0]
    t_sel = torch.gather(t.detach(), 0, idx.expand(1, prob.F, prob.P, 3))[0]
    return R_sel, t_sel


def _losses(prob: _Problem, state: dict[str, Tensor], R0: Tensor, exact: bool = False) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Total loss of the refinement stage, with the keypoints, root rotations and shapes."""
    cfg = prob.cfg
    shape = torch.sigmoid(state["shape"])
    M, joints = (prob.model.shape_terms if exact else prob.shape_terms)(shape)
    R = R0 @ axis_angle_to_matrix(state["root"])
    body, t = state["body"], state["t"]
    kp = prob.keypoints(M, joints, T.rotation_stack(R, body), t)
    full = torch.cat([torch.zeros_like(body[..., :1, :]), body], -2)
    loss = prob.reprojection(kp).mean()
    if prob.bones is not None:
        cos = (bone_directions(kp) * prob.bones).sum(-1)
        loss = loss + cfg.w_bones_3d * ((1 - cos) * prob.bone_weights).sum() / prob.bone_weights.sum().clamp_min(1)
    loss = loss + cfg.w_pose * body.pow(2).sum((-1, -2)).mean()
    loss = loss + cfg.w_limits * T.joint_limit_penalty(full, prob.axes).mean()
    loss = loss + cfg.w_shape * (shape - prob.shape_mean).pow(2).sum(-1).mean()
    if prob.F > 1:
        loss = loss + cfg.w_temporal_pose * (body[1:] - body[:-1]).pow(2).sum((-1, -2)).mean()
        loss = loss + cfg.w_temporal_pose * (R[1:] - R[:-1]).pow(2).sum((-1, -2)).mean()
        loss = loss + cfg.w_temporal_translation * (t[1:] - t[:-1]).pow(2).sum(-1).mean()
    if cfg.w_upright > 0:
        loss = loss + cfg.w_upright * T.trunk_tilt(kp, cfg.upright_scale, cfg.upright_knee_scale).mean()
    h, ok = T.lowest_ankle_height(kp, prob.target[..., 2], state["normal"], state["offset"], cfg.keypoint_threshold)
    if ok.any():
        s2 = cfg.ground_scale**2
        loss = loss + cfg.w_ground * (T.gmof(h.pow(2), cfg.ground_scale) / s2)[ok].mean()
        loss = loss + cfg.w_ground_roll * (state["normal"][0] / state["normal"].norm()).pow(2)
    return loss, kp, R, shape


def _refine(prob: _Problem, R0: Tensor, t0: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Joint refinement; returns shape [P, S], root [F, P, 3, 3], body pose, translation,
    keypoints [F, P, 17, 3] and the ground plane [4]."""
    cfg = prob.cfg
    state = {
        "root": torch.zeros(prob.F, prob.P, 3), "body": torch.zeros(prob.F, prob.P, prob.J - 1, 3),
        "t": t0.clone(), "shape": torch.logit(prob.shape_mean.clamp(1e-3, 1 - 1e-3)).expand(prob.P, -1).clone(),
        "normal": pitch_rotation(prob.pitch) @ torch.tensor([0.0, -1.0, 0.0]), "offset": torch.zeros(()),
    }  # fmt: skip
    with torch.no_grad():  # plane through the median lower ankle, normal = the camera's up
        kp = prob.keypoints(prob.M0, prob.joints0, T.rotation_stack(R0, state["body"]), t0)
        h, ok = T.lowest_ankle_height(kp, prob.target[..., 2], state["normal"], state["offset"], cfg.keypoint_threshold)
        state["offset"] = -h[ok].median() if ok.any() else torch.zeros(())
    for v in state.values():
        v.requires_grad_(True)
    opt = torch.optim.Adam(list(state.values()), lr=cfg.lr)
    for i in range(cfg.iterations):
        if i % cfg.relinearise_every == 0:
            prob.shape_terms.relinearise(torch.sigmoid(state["shape"]).detach())
        opt.zero_grad()
        loss, _, _, _ = _losses(prob, state, R0)
        loss.backward()
        opt.step()
    with torch.no_grad():
        _, kp, R, shape = _losses(prob, state, R0, exact=True)
        n = state["normal"] / state["normal"].norm()
        plane = torch.cat([n, state["offset"].reshape(1)])
    return shape, R, state["body"].detach(), state["t"].detach(), kp, plane


def _to_world(camera: Camera, joints0: Tensor, R: Tensor, t: Tensor) -> tuple[Tensor, Tensor]:
    """Camera-frame root rotations and translations -> the camera's world frame."""
    Rc, tc = camera.R.float(), camera.t.float()
    if Rc.ndim == 3:
        Rc, tc = Rc[0], tc[0]
    if torch.allclose(Rc, torch.eye(3)) and torch.allclose(tc, torch.zeros(3)):
        return R, t
    j0 = joints0[:, 0]  # [P, 3] root joint at rest
    R_w = Rc.T @ R
    t_w = (j0 + t - tc) @ Rc - j0  # R^T (j0 + t - t_cam) - j0, row vectors
    return R_w, t_w


def fit_bodies_detailed(perception, camera: Camera, body, config: FitConfig | None = None) -> BodyFit:
    """Fit ``body`` to ``perception.keypoints`` ([F, P, 17, 3]; an array works too)."""
    cfg = config or FitConfig()
    keypoints = np.asarray(getattr(perception, "keypoints", perception), dtype=np.float32)
    world = getattr(perception, "world_landmarks", None)
    if world is not None:
        from multiply.perception.keypoints import COCO_FROM_BLAZEPOSE

        world = np.asarray(world, np.float32)[..., COCO_FROM_BLAZEPOSE, :]
    K = camera.K.float().cpu()
    K = K[0] if K.ndim == 3 else K
    threads = torch.get_num_threads()
    torch.set_num_threads(cfg.threads)  # tiny tensors: more threads only add contention
    try:
        with torch.enable_grad():
            prob = _Problem(keypoints, K, (camera.height, camera.width), body, cfg, world)
            depth = initial_depth(prob.target, _rest_keypoints(prob), float(K[0, 0]), cfg.keypoint_threshold)
            R0, t0 = _global_stage(prob, depth)
            shape, R, body_pose, t, kp, plane = _refine(prob, R0, t0)
    finally:
        torch.set_num_threads(threads)
    proj = T.project(kp, K)
    err = (proj - prob.target[..., :2]).norm(dim=-1)
    conf = prob.target[..., 2] > 0
    rep = torch.where(conf, err, torch.zeros(())).sum(-1) / conf.sum(-1).clamp_min(1)
    rep = torch.where(conf.any(-1), rep, torch.full_like(rep, float("nan")))
    _, joints = prob.model.shape_terms(shape)
    R_w, t_w = _to_world(camera, joints.detach(), R.detach(), t)
    pose = torch.cat([T.matrix_to_axis_angle(R_w)[..., None, :], body_pose], -2)
    init = BodyInit(shape.detach(), pose.detach(), t_w.detach())
    return BodyFit(init, proj.detach().numpy(), rep.numpy(), plane.numpy(), K.numpy())


def _rest_keypoints(prob: _Problem) -> Tensor:
    """COCO keypoints [17, 3] of the mean shape at rest (for segment lengths)."""
    rot = torch.eye(3).expand(1, prob.J, 3, 3)
    return prob.keypoints(prob.M0[:1], prob.joints0[:1], rot, torch.zeros(1, 3))[0]


def fit_bodies(perception, camera: Camera, body, config: FitConfig | None = None) -> BodyInit:
    """``BodyInit(shape [P, S], pose [F, P, J, 3], translation [F, P, 3])`` for a perception."""
    return fit_bodies_detailed(perception, camera, body, config).init
