"""Body fitting: the fast keypoint body, rotations, and recovery of a known AnnyBody motion."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from multiply.body.anny_body import ADULT_PHENOTYPES
from multiply.body.rotations import axis_angle_to_matrix
from multiply.perception import fit_terms as T
from multiply.perception.fitting import (
    FitConfig,
    base_rotation,
    fit_bodies,
    fit_bodies_detailed,
    viterbi,
)
from multiply.rendering.camera import Camera, look_at


def test_keypoint_model_matches_the_body(anny) -> None:
    torch.manual_seed(0)
    shape, pose, t = torch.rand(3, 6), 0.4 * torch.randn(3, 21, 3), torch.randn(3, 3)
    model = T.KeypointModel(anny)
    M, joints = model.shape_terms(shape)
    kp = model.keypoints(M, joints, axis_angle_to_matrix(pose), t)
    assert (kp - anny.forward(shape, pose, t).keypoints).abs().max() < 2e-4
    lin = T.LinearisedShape(model)
    lin.relinearise(shape)
    M2, _ = lin(shape + 0.02)
    assert (M2 - model.shape_terms(shape + 0.02)[0]).abs().max() < 5e-3


def test_matrix_to_axis_angle_everywhere() -> None:
    aa = torch.randn(500, 3)
    aa = aa / aa.norm(dim=-1, keepdim=True) * torch.rand(500, 1) * math.pi
    R = axis_angle_to_matrix(aa)
    assert (axis_angle_to_matrix(T.matrix_to_axis_angle(R)) - R).abs().max() < 1e-5
    flip = torch.tensor([[-1.0, 0, 0], [0, 0, -1], [0, -1, 0]])  # angle pi, mixed-sign axis
    assert (axis_angle_to_matrix(T.matrix_to_axis_angle(flip)) - flip).abs().max() < 1e-5


def test_base_rotation_faces_the_camera() -> None:
    R = base_rotation()
    assert torch.allclose(R @ torch.tensor([0.0, 0, 1]), torch.tensor([0.0, -1, 0]))  # up -> -Y
    assert torch.allclose(R @ torch.tensor([0.0, -1, 0]), torch.tensor([0.0, 0, -1]))  # front -> camera
    assert torch.isclose(torch.det(R), torch.tensor(1.0))


def test_viterbi_prefers_few_switches() -> None:
    cost = np.array([[0, 1], [0.6, 0.4], [0, 1], [1, 0], [1, 0], [1, 0]], float)
    assert viterbi(cost, 0.5).tolist() == [0, 0, 0, 1, 1, 1]
    assert viterbi(cost, 0.0).tolist() == [0, 1, 0, 1, 1, 1]


def _scene(anny, F: int = 4):
    names = anny.joint_names
    pose = torch.zeros(F, 2, 21, 3)
    phase = torch.linspace(0, math.pi / 2, F)
    for p, yaw in enumerate((0.4, -2.5)):  # one facing the camera, one turned away
        Ry = torch.tensor([[math.cos(yaw), 0, math.sin(yaw)], [0, 1, 0], [-math.sin(yaw), 0, math.cos(yaw)]])
        pose[:, p, 0] = T.matrix_to_axis_angle(Ry @ base_rotation())
        pose[:, p, names.index("left_hip"), 0] = -0.4 * torch.sin(phase + p)
        pose[:, p, names.index("right_hip"), 0] = 0.4 * torch.sin(phase + p)
        pose[:, p, names.index("left_knee"), 0] = 0.5
        pose[:, p, names.index("right_elbow"), 2] = 0.5
    # The fit's prior shape: from 2D keypoints alone a taller person farther away looks the
    # same, so only a person of the prior's stature can be recovered in scale.
    shape = torch.tensor(ADULT_PHENOTYPES).expand(2, -1).clone()
    transl = torch.zeros(F, 2, 3)
    transl[:, 0] = torch.tensor([-0.7, 0.25, 4.0]) + torch.linspace(0, 0.2, F)[:, None] * torch.tensor([1.0, 0, 0])
    transl[:, 1] = torch.tensor([0.8, 0.25, 5.0])
    return shape, pose, transl


def _keypoints(anny, shape, pose, transl):
    F = pose.shape[0]
    out = anny.forward(shape[None].expand(F, -1, -1).reshape(-1, 6), pose.reshape(-1, 21, 3), transl.reshape(-1, 3))
    return out.keypoints.reshape(F, 2, 17, 3)


def test_fit_recovers_a_known_motion(anny) -> None:
    shape, pose, transl = _scene(anny)
    kp3 = _keypoints(anny, shape, pose, transl)
    cam = Camera.from_focal(512.0, 512, 512)
    uv, _ = cam.project(kp3)
    target = torch.cat([uv, torch.ones(*uv.shape[:-1], 1)], -1).numpy()
    fit = fit_bodies_detailed(target, cam, anny, FitConfig(iterations=150))
    init = fit.init
    assert init.shape.shape == (2, 6) and init.pose.shape == (4, 2, 21, 3) and init.translation.shape == (4, 2, 3)
    got = _keypoints(anny, init.shape, init.pose, init.translation)
    mpjpe = (got - kp3).norm(dim=-1).mean((0, 2))
    assert (mpjpe < 0.12).all(), mpjpe
    assert ((init.translation - transl).norm(dim=-1).mean(0) < 0.15).all()
    assert np.nanmax(fit.reprojection_px) < 3.0
    front = axis_angle_to_matrix(init.pose[:, :, 0]) @ torch.tensor([0.0, -1.0, 0.0])
    assert (front[:, 0, 2] < -0.5).all() and (front[:, 1, 2] > 0.5).all()  # towards / away


def test_fit_in_a_posed_camera_world(anny) -> None:
    shape, pose, transl = _scene(anny, F=2)
    R, t = look_at(torch.tensor([3.0, -1.0, 1.2]), torch.tensor([0.0, 0.0, 0.9]), torch.tensor([0.0, 0.0, 1.0]))
    cam = Camera.from_focal(400.0, 400, 300, R, t)
    # bodies given in the camera frame -> world, so that the camera sees them as in _scene
    kp_cam = _keypoints(anny, shape, pose, transl)
    kp_world = (kp_cam - t) @ R
    uv, z = cam.project(kp_world)
    assert (z > 0).all()
    target = torch.cat([uv, torch.ones(*uv.shape[:-1], 1)], -1).numpy()
    init = fit_bodies(target, cam, anny, FitConfig(iterations=80))
    got_world = _keypoints(anny, init.shape, init.pose, init.translation)
    uv2, _ = cam.project(got_world)
    assert (uv2 - uv).norm(dim=-1).mean() < 3.0  # the world-frame bodies project onto the keypoints
    assert (got_world - kp_world).norm(dim=-1).mean() < 0.2


def test_frames_without_keypoints_are_filled(anny) -> None:
    shape, pose, transl = _scene(anny)
    kp3 = _keypoints(anny, shape, pose, transl)
    cam = Camera.from_focal(512.0, 512, 512)
    uv, _ = cam.project(kp3)
    target = torch.cat([uv, torch.ones(*uv.shape[:-1], 1)], -1).numpy()
    target[1:3, 1, :, 2] = 0.0  # person 1 unseen in two frames
    fit = fit_bodies_detailed(target, cam, anny, FitConfig(iterations=80))
    assert np.isnan(fit.reprojection_px[1:3, 1]).all() and np.isfinite(fit.reprojection_px[:, 0]).all()
    assert (fit.init.translation[1:3, 1] - transl[1:3, 1]).norm(dim=-1).max() < 0.3


def test_world_landmarks_resolve_what_2d_keypoints_cannot(anny) -> None:
    """A torso bent towards the camera and an arm reaching forward look nearly the same in 2D
    as upright ones; BlazePose's 3D world landmarks (hip-centred, camera axes) tell them apart."""
    from types import SimpleNamespace

    from multiply.perception.fitting import bone_directions
    from multiply.perception.keypoints import COCO_FROM_BLAZEPOSE

    names = anny.joint_names
    shape, pose, transl = _scene(anny)
    for j in ("spine1", "spine2", "spine3"):
        pose[:, 0, names.index(j), 0] = 0.25  # bend about the lateral axis
    pose[:, 0, names.index("left_shoulder"), 0] = -0.9
    kp3 = _keypoints(anny, shape, pose, transl)
    cam = Camera.from_focal(512.0, 512, 512)
    uv, _ = cam.project(kp3)
    target = torch.cat([uv, torch.ones(*uv.shape[:-1], 1)], -1).numpy()
    world = np.zeros((*kp3.shape[:2], 33, 3), np.float32)
    world[..., COCO_FROM_BLAZEPOSE, :] = (kp3 - kp3[..., [11, 12], :].mean(-2, keepdim=True)).numpy()

    def bone_error(cfg: FitConfig) -> float:
        init = fit_bodies(SimpleNamespace(keypoints=target, world_landmarks=world), cam, anny, cfg)
        got = _keypoints(anny, init.shape, init.pose, init.translation)
        cos = (bone_directions(got) * bone_directions(kp3)).sum(-1).clamp(-1, 1)
        return float(torch.rad2deg(torch.acos(cos))[:, 0].mean())  # degrees, the bent person

    # The upright prior (on by default) would hold this deliberately bent trunk back a little
    # (6.8 degrees with both terms); the point here is what the landmarks alone add.
    without = bone_error(FitConfig(iterations=150, w_bones_3d=0.0, w_upright=0.0))
    with_3d = bone_error(FitConfig(iterations=150, w_bones_3d=1.0, w_upright=0.0))
    # Measured: 5.1 degrees mean bone error without, 3.8 with (exact keypoints; perspective
    # already says much here, real detections are where the term matters most).
    assert with_3d < 0.85 * without, (with_3d, without)
    assert with_3d < 5.0, with_3d


def _coco_body(tilt: float, knee: float = 0.0) -> torch.Tensor:
    """COCO-17 keypoints [17, 3] of a stick figure: legs along +Z (knees bent by ``knee`` rad,
    shins swung back), trunk tilted by ``tilt`` rad about X."""
    kp = torch.zeros(17, 3)
    kp[[11, 12]] = torch.tensor([[-0.1, 0.0, 0.9], [0.1, 0.0, 0.9]])  # hips
    kp[[13, 14]] = kp[[11, 12]] - torch.tensor([0.0, 0.0, 0.45])  # knees
    kp[[15, 16]] = kp[[13, 14]] + torch.tensor([0.0, math.sin(knee), -math.cos(knee)]) * 0.45  # ankles
    kp[[5, 6]] = kp[[11, 12]] + torch.tensor([0.0, -math.sin(tilt), math.cos(tilt)]) * 0.5  # shoulders
    return kp


def test_trunk_tilt_is_the_squared_angle_for_small_tilts_and_bounded_for_large() -> None:
    rho = 0.2
    assert float(T.trunk_tilt(_coco_body(0.0), rho, 0.3)) == pytest.approx(0.0, abs=1e-10)
    assert float(T.trunk_tilt(_coco_body(0.02), rho, 0.3)) == pytest.approx(0.02**2, rel=0.02)  # its square
    bent = [float(T.trunk_tilt(_coco_body(a), rho, 0.3)) for a in (0.5, 1.0, 1.5)]
    assert all(b < rho**2 for b in bent) and bent[2] - bent[1] < 0.1 * rho**2  # bending over: nearly flat
    kp = _coco_body(0.3).requires_grad_(True)
    T.trunk_tilt(kp, rho, 0.3).backward()
    assert kp.grad[[13, 14, 15, 16]].abs().max() == 0.0  # the legs are the reference only
    assert kp.grad[[5, 6]].abs().max() > 0.0
    # Bent knees swing the ankles back and tilt the leg axis: a crouch is not pulled upright.
    straight, crouch = float(T.trunk_tilt(_coco_body(0.3), rho, 0.3)), float(T.trunk_tilt(_coco_body(0.3, knee=1.0), rho, 0.3))
    assert crouch < 0.01 * straight



def test_landmark_pitch_reads_the_camera_pitch_from_standing_people() -> None:
    from multiply.perception.fitting import landmark_pitch, pitch_rotation

    pitch = 0.12  # camera looking 7 degrees down: world up is tilted towards the camera
    Rp = pitch_rotation(pitch)
    body = torch.stack([_coco_body(0.1) for _ in range(3)])  # [P, 17, 3], Z up
    to_camera = Rp @ base_rotation()  # body up -> the pitched camera's up
    world = (body @ to_camera.T)[None].expand(5, -1, -1, -1).clone()  # [F, P, 17, 3]
    world[:, 2] = body[2] @ base_rotation().T @ pitch_rotation(1.4).T  # one person lying down
    conf = np.ones((5, 3, 17), np.float32)
    assert landmark_pitch(world.numpy(), conf, 0.3) == pytest.approx(pitch, abs=1e-5)  # the median ignores the lying one
    assert pitch_rotation(pitch) @ torch.tensor([0.0, -1.0, 0.0]) == pytest.approx(
        torch.tensor([0.0, -math.cos(pitch), -math.sin(pitch)]))
    conf[..., 15] = 0.1  # no confident left ankle anywhere
    assert landmark_pitch(world.numpy(), conf, 0.3) is None


def test_a_pitched_camera_puts_people_on_the_right_floor(anny) -> None:
    """Two people on one floor, 4 and 5 m away, seen by a camera looking 8 degrees down. With
    the pitch read from the world landmarks the fitted floor tilts with the camera and both
    are placed at their depths; started level (the old fit) the floor stays level."""
    from types import SimpleNamespace

    from multiply.perception.fitting import pitch_rotation
    from multiply.perception.keypoints import COCO_FROM_BLAZEPOSE

    shape, pose, transl = _scene(anny)
    pose[:, :, anny.joint_names.index("left_knee"), 0] = 0.0  # both standing straight
    transl[:, :, 1] = 0.0
    kp_level = _keypoints(anny, shape, pose, transl)
    pitch = math.radians(8.0)
    Rp = pitch_rotation(pitch)
    pivot = torch.tensor([0.0, 0.0, 4.5])  # pitch the scene about a point between them
    kp3 = (kp_level - pivot) @ Rp.T + pivot
    cam = Camera.from_focal(512.0, 512, 512)
    uv, _ = cam.project(kp3)
    target = torch.cat([uv, torch.ones(*uv.shape[:-1], 1)], -1).numpy()
    world = np.zeros((*kp3.shape[:2], 33, 3), np.float32)
    world[..., COCO_FROM_BLAZEPOSE, :] = (kp3 - kp3[..., [11, 12], :].mean(-2, keepdim=True)).numpy()
    per = SimpleNamespace(keypoints=target, world_landmarks=world)
    true_up = Rp @ torch.tensor([0.0, -1.0, 0.0])

    def floor_and_depth(cfg: FitConfig) -> tuple[float, float]:
        fit = fit_bodies_detailed(per, cam, anny, cfg)
        got = _keypoints(anny, fit.init.shape, fit.init.pose, fit.init.translation)
        angle = math.degrees(math.acos(min(1.0, float(torch.from_numpy(fit.ground[:3]).float() @ true_up))))
        return angle, float((got[..., 2] - kp3[..., 2]).mean((0, 2)).abs().max())

    level_angle, level_depth = floor_and_depth(FitConfig(iterations=150, pitch_from_landmarks=False))
    angle, depth = floor_and_depth(FitConfig(iterations=150))
    # Measured: floor 6.7 -> 0.03 degrees off, the worse person's mean depth error 0.17 -> 0.03 m.
    assert level_angle > 6.0 and angle < 1.5, (level_angle, angle)
    assert depth < 0.5 * level_depth and depth < 0.08, (depth, level_depth)


def test_the_shape_prior_is_an_average_adult(anny) -> None:
    """Anny's all-0.5 phenotypes are a teenager; the fit's prior is a 1.70 m adult."""
    from multiply.perception.fitting import prior_shape

    def stature(shape: torch.Tensor) -> float:
        verts, _ = anny.rest(shape[None])
        return float(verts[0, :, 2].max() - verts[0, :, 2].min())

    mean, start = prior_shape(anny, FitConfig())
    assert torch.equal(mean, start) and torch.allclose(mean, torch.tensor(ADULT_PHENOTYPES))
    assert stature(mean) == pytest.approx(1.70, abs=0.02)
    assert stature(anny.default_shape(1)[0]) < 1.65  # what the prior had been
    mean, start = prior_shape(anny, FitConfig(shape_mean=(0.5,) * 3))  # does not fit Anny's 6
    assert torch.equal(mean, torch.full((6,), 0.5)) and torch.equal(start, anny.default_shape(1)[0])
