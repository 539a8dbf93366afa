"""The body fit to instance masks, on masks rasterised from known Anny bodies.

Two people side by side over 6 frames of a smooth motion; the fit starts from bodies moved by
7 cm and rotated by 0.15 rad per joint, and must bring the rendered masks and the body
translations in the image plane back towards the truth. Run on one thread (small ops, shared CPU).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from multiply.body.anny_body import AnnyBody
from multiply.rendering.camera import Camera, look_at
from multiply.rendering.raster import instance_masks, rasterize
from multiply.training.bodies import BodyInit
from multiply.training.silhouette import SilhouetteFitConfig, fit_to_masks

F_, P, H, W = 6, 2, 96, 96


def _cameras() -> Camera:
    R, t = look_at(torch.tensor([0.0, -4.0, 0.9]), torch.tensor([0.0, 0.0, 0.9]), torch.tensor([0.0, 0.0, 1.0]))
    K = torch.tensor([[110.0, 0.0, W / 2], [0.0, 110.0, H / 2], [0.0, 0.0, 1.0]])
    return Camera(K.expand(F_, 3, 3).clone(), R.expand(F_, 3, 3).clone(), t.expand(F_, 3).clone(), W, H)


def _truth(body: AnnyBody) -> BodyInit:
    shape = body.default_shape(P)
    pose = torch.zeros(F_, P, body.num_joints, 3)
    phase = torch.linspace(0, 1, F_)
    pose[:, 0, body.joint_names.index("left_shoulder"), 1] = -0.6 * phase
    pose[:, 1, body.joint_names.index("right_elbow"), 0] = 0.8 * phase
    trans = torch.zeros(F_, P, 3)
    trans[:, 0, 0], trans[:, 1, 0] = -0.45, 0.45
    trans[:, :, 1] = 0.1 * phase[:, None]
    return BodyInit(shape, pose, trans)


def _masks(body: AnnyBody, init: BodyInit, cams: Camera) -> torch.Tensor:
    out = torch.zeros(F_, P, H, W, dtype=torch.bool)
    with torch.no_grad():
        posed = body.forward(init.shape.repeat(F_, 1), init.pose.reshape(F_ * P, -1, 3), init.translation.reshape(F_ * P, 3))
        verts = posed.vertices.reshape(F_, P, -1, 3)
        for f in range(F_):
            frags = rasterize([verts[f, p] for p in range(P)], [body.faces] * P, cams[f])
            out[f] = instance_masks(frags, P)
    return out


def _iou(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a & b).sum() / (a | b).sum())


@pytest.fixture(scope="module")
def fitted(body):
    cams = _cameras()
    truth = _truth(body)
    masks = _masks(body, truth, cams)
    gen = torch.Generator().manual_seed(1)
    noisy = BodyInit(
        truth.shape.clone(),
        truth.pose + 0.15 / np.sqrt(3) * torch.randn(truth.pose.shape, generator=gen),
        truth.translation + torch.tensor([0.06, 0.0, -0.04]),
    )
    steps: list[int] = []
    res = fit_to_masks(
        body, noisy, masks, cams, SilhouetteFitConfig(iterations=80, vertices=800, pixels=300, w_temporal=30.0),
        on_step=lambda i, n: steps.append(i),
    )
    return truth, noisy, res, masks, cams, steps


def test_fit_brings_masks_and_translation_back(body, fitted):
    truth, noisy, res, masks, cams, _ = fitted
    iou_before = _iou(_masks(body, noisy, cams), masks)
    iou_after = _iou(_masks(body, res.init, cams), masks)
    assert iou_after > iou_before + 0.1, (iou_before, iou_after)
    print(f"mask IoU {iou_before:.3f} -> {iou_after:.3f}")
    assert iou_after > 0.75
    # Image-plane offsets (world x and z; the camera looks along +y) are what masks constrain;
    # depth is only weakly observable at this size (7 cm at 4 m is under a pixel of scale).
    lateral = [0, 2]
    err_before = (noisy.translation - truth.translation)[..., lateral].norm(dim=-1).mean()
    err_after = (res.init.translation - truth.translation)[..., lateral].norm(dim=-1).mean()
    print(f"image-plane translation error {err_before:.3f} -> {err_after:.3f} m")
    assert err_after < 0.5 * err_before, (err_before, err_after)
    assert res.losses[-1] < 0.5 * res.losses[0]
    assert res.inside_px < 1.0 and res.cover_px < 3.0


def test_progress_callback_and_shapes(fitted):
    truth, _, res, _, _, steps = fitted
    assert steps == list(range(1, 81))
    assert res.init.pose.shape == truth.pose.shape and res.init.translation.shape == truth.translation.shape
    assert res.init.shape.shape == truth.shape.shape
    assert bool(((res.init.shape >= 0) & (res.init.shape <= 1)).all())


def test_zero_iterations_returns_the_initialisation(body):
    cams = _cameras()
    truth = _truth(body)
    res = fit_to_masks(body, truth, _masks(body, truth, cams), cams, SilhouetteFitConfig(iterations=0))
    assert res.init is truth and res.losses == []


def _overlap_litres(body: AnnyBody, init: BodyInit, frame: int) -> float:
    import trimesh

    from multiply.evaluation.geometry import intersection_volume_l

    with torch.no_grad():
        posed = body.forward(init.shape, init.pose[frame], init.translation[frame])
    meshes = [trimesh.Trimesh(posed.vertices[p].numpy(), body.faces.numpy(), process=False) for p in range(P)]
    return intersection_volume_l(meshes[0], meshes[1], pitch=0.02)


def test_interpenetrating_bodies_are_pushed_apart(body):
    """Two bodies 30 cm apart overlap by their arms and shoulders; with no data term (as in a raw-video fit
    whose keypoints leave depth free) only the interpenetration term can separate them."""
    cams = _cameras()
    truth = _truth(body)
    start = BodyInit(truth.shape.clone(), truth.pose.clone(), truth.translation.clone())
    start.translation[:, 0, 0], start.translation[:, 1, 0] = -0.15, 0.15
    masks = _masks(body, start, cams)
    cfg = SilhouetteFitConfig(iterations=100, vertices=800, w_inside=0.0, w_cover=0.0, w_interpenetration=1.0)
    before = _overlap_litres(body, start, 0)
    assert before > 1.0, before
    off = fit_to_masks(body, start, masks, cams, dataclasses.replace(cfg, w_interpenetration=0.0)).init
    on = fit_to_masks(body, start, masks, cams, cfg).init
    after_off, after_on = _overlap_litres(body, off, 0), _overlap_litres(body, on, 0)
    print(f"overlap {before:.2f} l -> {after_off:.2f} l without the term, {after_on:.2f} l with it")
    assert after_off > 0.8 * before
    assert after_on < 0.1 * before


def test_keypoints_alone_fit_and_the_mask_distances_are_still_reported(body):
    """Segmented masks are not trusted: the fit runs on the keypoints only (w_inside = w_cover = 0,
    the presets' ``fit_segmented``). The cover term is then measured once, for the report."""
    cams = _cameras()
    truth = _truth(body)
    with torch.no_grad():
        posed = body.forward(truth.shape.repeat(F_, 1), truth.pose.reshape(F_ * P, -1, 3), truth.translation.reshape(F_ * P, 3))
    kp3 = posed.keypoints.reshape(F_, P * 17, 3)
    uv = cams.project(kp3)[0].reshape(F_, P, 17, 2)
    keypoints = torch.cat([uv, torch.ones(F_, P, 17, 1)], -1)
    start = BodyInit(truth.shape.clone(), truth.pose.clone(), truth.translation + torch.tensor([0.08, 0.0, 0.05]))
    cfg = SilhouetteFitConfig(iterations=60, vertices=800, w_inside=0.0, w_cover=0.0, w_temporal=30.0)
    res = fit_to_masks(body, start, _masks(body, truth, cams), cams, cfg, keypoints=keypoints)
    lateral = [0, 2]
    err_before = (start.translation - truth.translation)[..., lateral].norm(dim=-1).mean()
    err_after = (res.init.translation - truth.translation)[..., lateral].norm(dim=-1).mean()
    assert err_after < 0.5 * err_before, (err_before, err_after)
    assert np.isfinite(res.cover_px) and np.isfinite(res.inside_px)
    assert res.cover_px < 3.0, res.cover_px  # the bodies are back on their masks


def test_joint_keypoints_follow_the_driven_joints():
    from multiply.body import load_body_model
    from multiply.training.silhouette import joint_keypoints

    names = list(load_body_model("anny").joint_names)
    table = dict(zip(names, joint_keypoints(names), strict=True))
    assert table["left_elbow"] == [9] and table["right_elbow"] == [10]  # the elbow places the wrist
    assert table["left_knee"] == [15] and table["left_hip"] == [13]
    assert table["left_wrist"] == [] and table["right_ankle"] == []  # COCO has no hand or toe
    assert joint_keypoints(["unknown"]) == [[]]
    assert all(0 <= k < 17 for kps in table.values() for k in kps)
