"""Confidence threshold of the confidence-guided alternation (paper sec. 3.4), and the final
prompting round on the exported meshes (real `prompted` segmenter on rendered Anny bodies)."""

from __future__ import annotations

import pytest

from multiply.training.prompting import confidence_threshold, refresh_steps
from multiply.training.schedule import Schedule, Stage, multiply_schedule


def test_median_threshold_marks_half_the_frames_unreliable():
    conf = [0.6, 0.85, 0.9, 0.95]
    t = confidence_threshold(conf)
    assert t == pytest.approx(0.875)
    assert sum(c >= t for c in conf) == 2


def test_refresh_steps_start_after_warmup_skip_contact_stages_and_do_not_grow_with_steps():
    # 1200 steps and two 60-step contact stages: warm-up 200, contact at 333-393 and 660-720.
    schedule = multiply_schedule(1200, contact_steps=60)
    assert refresh_steps(schedule, 3) == [200, 573, 947]
    assert len(refresh_steps(multiply_schedule(4800, contact_steps=60), 3)) == 3
    assert refresh_steps(schedule, 0) == []
    # A target that lands in a contact stage waits for the next rendering step (both targets
    # land on step 20 here, which re-prompts once).
    stages = Schedule([Stage("warmup", 10), Stage("contact", 10, mode="contact"), Stage("joint", 10)])
    assert refresh_steps(stages, 2) == [20]
    # Nothing to render after the target: dropped, never a step past the end.
    tail = Schedule([Stage("warmup", 10), Stage("contact", 10, mode="contact")])
    assert refresh_steps(tail, 2) == []


def test_reliable_iou_caps_the_median():
    conf = [0.6, 0.85, 0.9, 0.95]
    t = confidence_threshold(conf, reliable_iou=0.8)
    assert t == pytest.approx(0.8)
    assert [c >= t for c in conf] == [False, True, True, True]  # only the outlier frame is frozen
    # A cap above the median changes nothing.
    assert confidence_threshold(conf, reliable_iou=0.99) == pytest.approx(0.875)


# ----------------------------------------------------------------------------- final round


def _two_people_scene(body):
    """3 frames of two Anny bodies side by side, drawn as flat colours on a striped backdrop;
    returns (SceneData, BodyParams, true instance masks [F, P, H, W])."""
    import numpy as np
    import torch

    from multiply.rendering.camera import Camera, look_at
    from multiply.rendering.raster import instance_masks, rasterize
    from multiply.training.bodies import BodyInit, BodyParams
    from multiply.training.data import SceneData

    F, P, H, W = 3, 2, 128, 128
    R, t = look_at(torch.tensor([0.0, -3.0, 0.9]), torch.tensor([0.0, 0.0, 0.9]), torch.tensor([0.0, 0.0, 1.0]))
    K = torch.tensor([[130.0, 0.0, W / 2], [0.0, 130.0, H / 2], [0.0, 0.0, 1.0]])
    cams = Camera(K.expand(F, 3, 3).clone(), R.expand(F, 3, 3).clone(), t.expand(F, 3).clone(), W, H)
    trans = torch.zeros(F, P, 3)
    trans[:, 0, 0], trans[:, 1, 0] = -0.4, 0.4
    trans[:, :, 0] += torch.tensor([-0.5, 0.0, 0.5])[:, None]  # they walk right: the backdrop shows
    init = BodyInit(body.default_shape(P), torch.zeros(F, P, body.num_joints, 3), trans)
    bodies = BodyParams(body, init)
    with torch.no_grad():
        verts = bodies.posed_all().vertices.reshape(F, P, -1, 3)
    truth = torch.stack([instance_masks(rasterize([verts[f, p] for p in range(P)], [body.faces] * P, cams[f]), P)
                         for f in range(F)])
    tiles = np.random.default_rng(0).integers(90, 170, (H // 8, W // 8, 3)).astype(np.uint8)
    images = np.broadcast_to(np.kron(tiles, np.ones((8, 8, 1), np.uint8))[None], (F, H, W, 3)).copy()
    for p, colour in enumerate(((220, 40, 40), (40, 40, 220))):
        images[truth[:, p].numpy()] = colour
    data = SceneData(torch.from_numpy(images), truth.clone(), cams, init, list(range(F)))
    return data, bodies, truth, verts


def test_final_round_prompts_from_exported_meshes_and_improves_them(body):
    """``segment_exported``: a shrunken exported mesh is a poor prompt; the segmenter's masks
    recover the true silhouettes, replace ``data.masks``, and the round is labelled "final"."""
    import numpy as np

    from multiply.segmentation import make_segmenter
    from multiply.training.prompting import PromptingConfig, iou, segment_exported

    data, bodies, truth, verts = _two_people_scene(body)
    faces = body.faces.numpy()
    # Exported meshes 8 % too thin about each person's vertical axis: masks miss the outline.
    meshes = []
    for p in range(2):
        v = verts[:, p].numpy().copy()
        centre = v.mean(1, keepdims=True)
        v[..., :2] = centre[..., :2] + 0.92 * (v[..., :2] - centre[..., :2])
        meshes.append((v, faces))
    data.masks.zero_()
    record = segment_exported(bodies, meshes, data, make_segmenter("prompted"), PromptingConfig(), 7)
    assert record.source == "final" and record.step == 7 and len(record.confidence) == 3
    assert record.plate_frames == 3  # a static camera, people moving: the plate cue is on
    got = [iou(data.masks[f, p].numpy(), truth[f, p].numpy()) for f in range(3) for p in range(2)]
    prompt = [iou(_mesh_masks(meshes, data, f)[p], truth[f, p].numpy()) for f in range(3) for p in range(2)]
    print(f"IoU vs truth: prompts {np.mean(prompt):.3f}, final masks {np.mean(got):.3f}")
    assert np.mean(got) > np.mean(prompt) + 0.05 and min(got) > 0.85, (prompt, got)


def _mesh_masks(meshes, data, f: int):
    import torch

    from multiply.rendering.raster import instance_masks, rasterize

    verts = [torch.from_numpy(v[f]).float() for v, _ in meshes]
    faces = [torch.from_numpy(fc).long() for _, fc in meshes]
    return instance_masks(rasterize(verts, faces, data.cameras[f]), len(meshes)).numpy()


def test_final_round_falls_back_to_the_body_for_an_empty_mesh(body):
    import numpy as np

    from multiply.segmentation import make_segmenter
    from multiply.training.prompting import PromptingConfig, iou, segment_exported

    data, bodies, truth, verts = _two_people_scene(body)
    meshes = [(verts[:, 0].numpy(), body.faces.numpy()), (np.zeros((3, 0, 3), np.float32), np.zeros((0, 3), np.int64))]
    segment_exported(bodies, meshes, data, make_segmenter("prompted"), PromptingConfig(), 0)
    assert all(iou(data.masks[f, 1].numpy(), truth[f, 1].numpy()) > 0.85 for f in range(3))
