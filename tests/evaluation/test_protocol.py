"""The ``multiply evaluate`` protocol on a tiny ground truth built here.

The scene: Anny bodies posed with small random joint rotations, standing side by side so that
their hands touch (contact), "clothed" ground-truth meshes = the naked body pushed 1.5 cm out
along its vertex normals (a stand-in for garments), masks and images drawn with the real
rasteriser from the input camera and from a novel camera in the sibling ``novel/`` directory.
When ``multiply.synthetic.synth`` exists the same checks also run on a real synthetic scene.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from PIL import Image

from multiply.evaluation import (
    protocol,
    protocol_bodies,
    protocol_common,
    protocol_geometry,
    protocol_views,
)
from multiply.evaluation.geometry import p2s_cm
from multiply.evaluation.protocol import evaluate
from multiply.export.writer import write_png
from multiply.progress import MultiplyError
from multiply.rendering.camera import Camera, look_at
from multiply.rendering.raster import interpolate, rasterize, vertex_normals

SIZE = 96
FRAMES = 4
CLOTH = 0.015  # m, how far the "clothes" sit outside the naked body


@pytest.fixture(scope="module")
def body():
    return protocol_bodies._anny()


def _camera(eye, size: int = SIZE) -> Camera:
    R, t = look_at(torch.tensor(eye, dtype=torch.float32), torch.zeros(3), torch.tensor([0.0, 0.0, 1.0]))
    return Camera.from_focal(1.55 * size, size, size, R, t)


def _draw(cam: Camera, verts: list[np.ndarray], faces: np.ndarray, colors: list[np.ndarray]):
    """(uint8 rgb image, uint8 instance ids, depth) of the meshes seen by ``cam``."""
    v = [torch.from_numpy(x).float() for x in verts]
    f = [torch.from_numpy(faces).long() for _ in verts]
    frags = rasterize(v, f, cam)
    rgb = interpolate(frags, v, f, cam, [torch.from_numpy(c / 255.0).float() for c in colors])
    image = (rgb.clamp(0, 1).numpy() * 255 + 0.5).astype(np.uint8)
    ids = (frags.instance.numpy() + 1).astype(np.uint8)
    return image, ids, frags.depth.numpy()


def _write_view(root: Path, cams: list[Camera], posed: list[np.ndarray], faces, colors) -> list:
    """images/, masks/ and cameras.json of one camera per frame under ``root``; returns depths."""
    depths = []
    for i, cam in enumerate(cams):
        image, ids, depth = _draw(cam, [p[i] for p in posed], faces, colors)
        write_png(root / "images" / f"{i:04d}.png", image)
        write_png(root / "masks" / f"{i:04d}.png", ids)
        depths.append(depth)
    cam_json = {"frames": [c.to_dict() for c in cams], "width": cams[0].width, "height": cams[0].height}
    (root / "cameras.json").write_text(json.dumps(cam_json))
    return depths


def make_scene(root: Path, body, people: int = 2, seed: int = 0, frames: int = FRAMES,
               size: int = SIZE) -> Path:
    """A ``multiply synth``-shaped scene under ``root`` (``gt/`` and ``novel/``); returns root."""
    rng = np.random.default_rng(seed)
    gt = root / "gt"
    shape = np.clip(0.5 + rng.normal(0, 0.05, (people, 6)), 0, 1).astype(np.float32)
    pose = rng.normal(0, 0.04, (frames, people, 21, 3)).astype(np.float32)
    pose[:, :, 0] = 0.0
    translation = np.zeros((frames, people, 3), np.float32)
    for p in range(people):
        translation[:, p, 0] = (p - (people - 1) / 2) * 0.96  # 96 cm apart: the hands touch
    translation[:, :, 1] += np.linspace(0, 0.1, frames)[:, None]
    faces = body.faces.numpy()
    naked, joints, coco, clothed = [], [], [], []
    with torch.no_grad():
        for p in range(people):
            out = body(torch.from_numpy(shape[p]).expand(frames, -1).contiguous(),
                       torch.from_numpy(pose[:, p]), torch.from_numpy(translation[:, p]))
            naked.append(out.vertices.double().numpy())
            joints.append(out.joints.numpy())
            coco.append(out.keypoints.numpy())
            normals = torch.stack([vertex_normals(v, body.faces) for v in out.vertices])
            clothed.append((out.vertices + CLOTH * normals).double().numpy())
    colors = []
    for p in range(people):
        base = np.array([200, 60, 60]) if p == 0 else np.array([60, 90, 200])
        shade = (clothed[p][0][:, 2:3] + 1.0) / 2.0  # a vertical gradient as "texture"
        colors.append(np.clip(base * (0.5 + 0.5 * shade), 0, 255).astype(np.uint8))
    cams = [_camera([0.0, -4.0, 0.2], size) for _ in range(frames)]
    novel = [_camera([2.5, -3.0, 0.8], size) for _ in range(frames)]
    depths = _write_view(gt, cams, clothed, faces, colors)
    _write_view(root / "novel", novel, clothed, faces, colors)
    np.savez_compressed(gt / "depth.npz", depth=np.stack(depths).astype(np.float32))
    np.savez_compressed(gt / "body_params.npz", shape=shape, pose=pose, translation=translation)
    j3, k3 = np.stack(joints, 1), np.stack(coco, 1)
    np.savez_compressed(
        gt / "keypoints.npz", joints3d=j3, coco3d=k3,
        joints2d=np.stack([[cams[f].project(torch.from_numpy(j3[f, p]))[0].numpy() for p in range(people)] for f in range(frames)]),
        coco2d=np.stack([[cams[f].project(torch.from_numpy(k3[f, p]))[0].numpy() for p in range(people)] for f in range(frames)]),
        coco_visible=np.ones(k3.shape[:3], bool),
    )
    (gt / "meshes").mkdir()
    for p in range(people):
        np.savez_compressed(gt / "meshes" / f"person_{p}.npz", faces=faces.astype(np.int32),
                            canonical=naked[p][0].astype(np.float32),
                            posed=clothed[p].astype(np.float32), colors=colors[p])
    scene = {"num_frames": frames, "width": size, "height": size,
             "people": [{"id": str(p)} for p in range(people)]}
    (gt / "scene.json").write_text(json.dumps(scene))
    return root


def as_reconstruction(gt: Path, out: Path, *, ids=None, vertices=None, faces=None,
                      joint_offset=0.0, people=None) -> Path:
    """A ``multiply reconstruct``-shaped directory made of ground-truth data.

    ``vertices(p, posed, faces) -> posed'`` edits the meshes; ``ids`` renames people (and their
    order follows the list); ``people`` keeps only those gt indices.
    """
    params = dict(np.load(gt / "body_params.npz"))
    kp = dict(np.load(gt / "keypoints.npz"))
    P = params["pose"].shape[1]
    keep = list(range(P)) if people is None else list(people)
    ids = [str(p) for p in keep] if ids is None else list(ids)
    F = params["pose"].shape[0]
    out.mkdir(parents=True)
    np.savez_compressed(
        out / "poses.npz",
        shape=params["shape"][keep], pose=params["pose"][:, keep],
        translation=params["translation"][:, keep],
        joints=kp["joints3d"][:, keep] + joint_offset, keypoints=kp["coco3d"][:, keep] + joint_offset,
        frame_ids=np.arange(F), person_ids=np.array(ids), joint_names=np.array(["j"] * 21),
        body_model=np.array("anny"),
    )
    for pid, p in zip(ids, keep, strict=True):
        m = dict(np.load(gt / "meshes" / f"person_{p}.npz"))
        f = m["faces"] if faces is None else faces
        posed = m["posed"] if vertices is None else vertices(p, m["posed"], f)
        colors = m["colors"] if len(m["colors"]) == posed.shape[1] else np.full((posed.shape[1], 3), 128, np.uint8)
        d = out / "people" / pid
        d.mkdir(parents=True)
        np.savez_compressed(d / "posed.npz", faces=f, vertices=posed.astype(np.float32),
                            colors=colors, frame_ids=np.arange(F))
    (out / "masks").mkdir()
    for png in sorted((gt / "masks").glob("*.png")):
        ids_img = np.asarray(Image.open(png))
        remap = np.zeros(256, np.uint8)
        for new, p in enumerate(keep):
            remap[p + 1] = new + 1
        write_png(out / "masks" / png.name, remap[ids_img])
    (out / "report.json").write_text("{}")
    return out


def _offset_normals(dist: float):
    def edit(p, posed, faces):
        f = torch.from_numpy(np.asarray(faces)).long()
        out = [v + dist * vertex_normals(v, f) for v in torch.from_numpy(posed).double()]
        return torch.stack(out).numpy()

    return edit


@pytest.fixture(scope="module")
def scene(tmp_path_factory, body) -> Path:
    return make_scene(tmp_path_factory.mktemp("scene"), body)


def _strict_json(result: dict) -> None:
    json.dumps(result, allow_nan=False)


def _check_contract(result: dict) -> None:
    for key in ("v_iou", "chamfer_cm", "p2s_cm", "nc", "psnr", "ssim", "lpips", "mpjpe_mm",
                "mve_mm", "cd_mm", "pcdr", "seg_iou", "seg_precision", "seg_recall", "seg_f1",
                "per_person", "frames_evaluated", "aligned", "depth_aligned", "notes"):
        assert key in result, key
    for key in protocol.SCENE_METRICS:
        if result[key] is None:
            assert key in result["notes"], key
    _strict_json(result)


def test_ground_truth_against_itself_is_perfect(scene: Path) -> None:
    r = evaluate(scene / "gt", scene, max_frames=2)  # the scene root is accepted for the gt
    _check_contract(r)
    assert r["frames_evaluated"] == [0, FRAMES - 1]
    assert r["reconstruction_is_ground_truth"] and r["matching"] == "id"
    assert r["chamfer_cm"] == 0.0 and r["p2s_cm"] == pytest.approx(0.0, abs=1e-6)
    assert r["v_iou"] == 1.0 and r["nc"] == pytest.approx(1.0)
    assert r["mpjpe_mm"] == 0.0 and r["mve_mm"] == 0.0 and r["aligned"]["mpjpe_mm"] == 0.0
    assert r["aligned"]["chamfer_cm"] == 0.0
    assert r["interpenetration_l"] == r["interpenetration_gt_l"] >= 0.0
    assert r["pcdr"] == 1.0
    for k in ("seg_iou", "seg_precision", "seg_recall", "seg_f1"):
        assert r[k] == 1.0
    assert r["psnr"] == protocol.PSNR_CAP_DB and r["ssim"] == pytest.approx(1.0)
    assert r["lpips"] == 0.0 or "multiply assets fetch" in r["notes"]["lpips"]
    assert r["full_frame"]["psnr"] == protocol.PSNR_CAP_DB and r["full_frame"]["ssim"] == pytest.approx(1.0)
    # The clothed hands touch: contact pairs exist, and a perfect body reproduces their gt
    # distance: at most the threshold plus the clothes on both sides.
    assert r["cd_mm"] is not None and r["cd_mm"] == pytest.approx(r["cd_gt_mm"])
    assert 0.0 <= r["cd_mm"] < 1000 * (protocol.CONTACT_THRESHOLD + 2 * CLOTH)
    assert [p["id"] for p in r["per_person"]] == ["0", "1"]


def test_copied_reconstruction_is_perfect_too(scene: Path, tmp_path: Path) -> None:
    out = as_reconstruction(scene / "gt", tmp_path / "out")
    r = evaluate(out, scene / "gt", max_frames=1)
    _check_contract(r)
    assert r["frames_evaluated"] == [0]
    assert not r["reconstruction_is_ground_truth"]
    assert r["chamfer_cm"] == 0.0 and r["v_iou"] == 1.0 and r["mpjpe_mm"] == 0.0
    assert r["seg_iou"] == 1.0
    # Re-rendered with the same rasteriser: only the uint8 rounding of the gt images differs.
    assert r["psnr"] > 40 and r["ssim"] > 0.98


def test_mesh_masks_are_scored_beside_the_instance_masks(scene: Path, tmp_path: Path) -> None:
    """``mesh_seg_iou`` scores ``mesh_masks/`` (the rasterised meshes) and leaves ``seg_iou`` to
    ``masks/``; without the directory it is null with a note."""
    out = as_reconstruction(scene / "gt", tmp_path / "recon")
    r = evaluate(out, scene / "gt", max_frames=2)
    assert r["mesh_seg_iou"] is None and "mesh_masks" in r["notes"]["mesh_seg_iou"]
    (out / "mesh_masks").mkdir()
    for png in sorted((out / "masks").glob("*.png")):
        ids = np.asarray(Image.open(png))
        write_png(out / "mesh_masks" / png.name, np.roll(ids, 6, axis=1))  # meshes 6 px off
    r = evaluate(out, scene / "gt", max_frames=2)
    _check_contract(r)
    assert r["seg_iou"] == 1.0
    assert 0.0 < r["mesh_seg_iou"] < 0.9, r["mesh_seg_iou"]


def test_meshes_pushed_out_2cm(scene: Path, tmp_path: Path) -> None:
    out = as_reconstruction(scene / "gt", tmp_path / "out", vertices=_offset_normals(0.02))
    r = evaluate(out, scene / "gt", max_frames=1)
    # Every pred point is at most 2 cm from the gt surface (exactly 2 cm on convex parts; less
    # in folds such as the armpits, where the offset surface comes closer to another part).
    assert 1.4 < r["p2s_cm"] <= 2.0 + 1e-6
    assert 1.4 < r["chamfer_cm"] < 2.1
    assert r["v_iou"] < 0.9
    assert r["mpjpe_mm"] == 0.0 and r["mve_mm"] == 0.0  # joints and body params untouched
    assert r["seg_iou"] == 1.0  # masks copied
    # The whole-frame figures: the same squared error spread over the frame instead of the
    # crop (both are black outside it), so PSNR gains exactly 10 log10(frame / crop area).
    ff = r["full_frame"]
    h, w = protocol_views.read_image(scene / "novel" / "images" / "0000.png").shape[:2]
    assert r["psnr"] < ff["psnr"] <= r["psnr"] + 10 * np.log10(h * w / protocol_views.MIN_CROP**2) + 1e-6
    assert ff["ssim"] > r["ssim"]


def test_translation_is_removed_by_centroid_alignment(scene: Path, tmp_path: Path) -> None:
    shift = np.array([0.02, 0.0, 0.0])
    out = as_reconstruction(scene / "gt", tmp_path / "out", vertices=lambda p, v, f: v + shift,
                            joint_offset=shift)
    r = evaluate(out, scene / "gt", max_frames=1)
    assert r["chamfer_cm"] > 0.3
    assert r["aligned"]["chamfer_cm"] == pytest.approx(0.0, abs=1e-3)
    assert r["aligned"]["v_iou"] > 0.97
    assert r["mpjpe_mm"] == pytest.approx(20.0, abs=1e-3)
    assert r["aligned"]["mpjpe_mm"] == pytest.approx(0.0, abs=1e-3)


def test_monocular_scale_is_removed_by_depth_alignment(scene: Path, tmp_path: Path) -> None:
    """A person scaled about the camera centre has the same image (masks, keypoints), only a
    different stature and distance: depth alignment undoes exactly that, centroid alignment only
    the position, camera space neither."""
    centre, s = np.array([0.0, -4.0, 0.2]), 1.03  # the scene's camera (see make_scene)
    out = as_reconstruction(scene / "gt", tmp_path / "out", vertices=lambda p, v, f: centre + s * (v - centre))
    poses = dict(np.load(out / "poses.npz"))
    for key in ("joints", "keypoints"):
        poses[key] = centre + s * (poses[key] - centre)
    np.savez_compressed(out / "poses.npz", **poses)
    r = evaluate(out, scene / "gt", max_frames=1)
    assert r["v_iou"] < 0.6
    assert r["depth_aligned"]["v_iou"] > 0.97 and r["depth_aligned"]["chamfer_cm"] < 0.1
    assert r["v_iou"] < r["aligned"]["v_iou"] < r["depth_aligned"]["v_iou"]
    assert r["mpjpe_mm"] > 100.0  # 3 % of about 4 m
    assert r["depth_aligned"]["mpjpe_mm"] < 2.0
    assert set(r["per_person"][0]["depth_aligned"]) == set(protocol.ALIGNED_METRICS)
    _check_contract(r)


def test_naked_body_scores_against_clothed_gt(scene: Path, tmp_path: Path, body) -> None:
    params = np.load(scene / "gt" / "body_params.npz")

    def naked(p, posed, faces):
        F = params["pose"].shape[0]
        with torch.no_grad():
            out = body(torch.from_numpy(params["shape"][p]).expand(F, -1).contiguous(),
                       torch.from_numpy(params["pose"][:, p]), torch.from_numpy(params["translation"][:, p]))
        return out.vertices.numpy()

    out = as_reconstruction(scene / "gt", tmp_path / "out", vertices=naked)
    r = evaluate(out, scene / "gt", max_frames=1)
    print(f"naked body vs clothed gt: chamfer {r['chamfer_cm']:.3f} cm, p2s {r['p2s_cm']:.3f} cm")
    assert r["chamfer_cm"] >= 0.5
    assert r["mpjpe_mm"] == 0.0 and r["mve_mm"] == 0.0


def test_people_matched_by_position_when_ids_differ(scene: Path, tmp_path: Path) -> None:
    out = as_reconstruction(scene / "gt", tmp_path / "out", ids=["b", "a"], people=[1, 0])
    r = evaluate(out, scene / "gt", max_frames=1)
    assert r["matching"] == "hungarian"
    assert [p["matched_id"] for p in r["per_person"]] == ["a", "b"]
    assert r["chamfer_cm"] == 0.0 and r["mpjpe_mm"] == 0.0 and r["seg_iou"] == 1.0


def test_missing_person_is_reported(scene: Path, tmp_path: Path) -> None:
    out = as_reconstruction(scene / "gt", tmp_path / "out", people=[0], ids=["x"])
    r = evaluate(out, scene / "gt", max_frames=1)
    _check_contract(r)
    missed = r["per_person"][1]
    assert missed["matched_id"] is None and missed["chamfer_cm"] is None
    assert "no match" in missed["notes"]["chamfer_cm"]
    assert missed["seg_iou"] == 0.0  # an empty prediction of a visible person
    assert r["chamfer_cm"] == 0.0  # geometry averages over the reconstructed people
    assert r["seg_iou"] == pytest.approx(0.5)
    assert r["cd_mm"] is None and "cd_mm" in r["notes"]


def test_single_person_has_no_pcdr_or_contact(tmp_path: Path, body) -> None:
    root = make_scene(tmp_path / "one", body, people=1)
    r = evaluate(root / "gt", root / "gt", max_frames=1)
    _check_contract(r)
    assert r["pcdr"] is None and "two people" in r["notes"]["pcdr"]
    assert r["cd_mm"] is None and "no contact" in r["notes"]["cd_mm"]


def test_missing_lpips_weights_are_a_note(scene: Path, tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("MULTIPLY_HOME", str(tmp_path / "empty"))
    r = evaluate(scene / "gt", scene / "gt", max_frames=1)
    assert r["lpips"] is None and "multiply assets fetch" in r["notes"]["lpips"]
    assert r["psnr"] == protocol.PSNR_CAP_DB


def test_missing_novel_view_is_a_note(scene: Path, tmp_path: Path) -> None:
    shutil.copytree(scene / "gt", tmp_path / "gt")
    r = evaluate(tmp_path / "gt", tmp_path / "gt", max_frames=1)
    for k in ("psnr", "ssim", "lpips"):
        assert r[k] is None and "novel" in r["notes"][k]
        assert r["full_frame"][k] is None
    assert r["chamfer_cm"] == 0.0


def test_neither_directory_raises(scene: Path, tmp_path: Path) -> None:
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "notes.txt").write_text("hello")
    with pytest.raises(MultiplyError) as err:
        evaluate(tmp_path / "junk", scene / "gt")
    assert err.value.code == "invalid_input" and "\n" not in err.value.message
    with pytest.raises(MultiplyError):
        evaluate(scene / "gt", tmp_path / "junk")  # a gt that is not a gt
    with pytest.raises(MultiplyError):
        evaluate(tmp_path / "missing", scene / "gt")


def test_cli_exit_codes(scene: Path, tmp_path: Path, capsys) -> None:
    from multiply.cli import main

    (tmp_path / "junk").mkdir()
    assert main(["evaluate", str(tmp_path / "junk"), str(scene / "gt"), "--json"]) == 2
    assert "invalid_input" in capsys.readouterr().err
    assert main(["evaluate", str(scene / "gt"), str(scene / "gt"), "--json", "--frames", "1"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["chamfer_cm"] == 0.0 and r["frames_evaluated"] == [0]


def test_p2s_on_subdivided_gt_is_the_same_as_p2s_cm() -> None:
    a = trimesh.creation.icosphere(subdivisions=2, radius=0.5)
    b = trimesh.creation.box(extents=(0.9, 0.7, 1.2))
    v, f = trimesh.remesh.subdivide_to_size(b.vertices, b.faces, max_edge=protocol_common.P2S_MAX_EDGE)
    fine = trimesh.Trimesh(v, f, process=False)
    expected = p2s_cm(a, b, n=protocol.P2S_SAMPLES)
    assert protocol_geometry._p2s_cm(a, fine) == pytest.approx(expected, rel=1e-9)


def test_frames_are_evenly_spaced_among_common_frames(scene: Path, tmp_path: Path) -> None:
    from multiply.evaluation.loaders import load_record

    gt = load_record(scene / "gt", "ground truth")
    assert protocol.select_frames(gt, gt, 8) == list(range(FRAMES))
    assert protocol.select_frames(gt, gt, 3) == [0, 2, 3]
    assert protocol.select_frames(gt, gt, 1) == [0]
    out = as_reconstruction(scene / "gt", tmp_path / "out")
    poses = dict(np.load(out / "poses.npz"))
    poses["frame_ids"] = np.array([1, 2, 3, 7])  # frame 7 is not in the gt
    np.savez(out / "poses.npz", **poses)
    pred = load_record(out, "reconstruction")
    assert protocol.select_frames(pred, gt, 2) == [1, 3]
    poses["frame_ids"] = np.array([7, 8, 9, 10])
    np.savez(out / "poses.npz", **poses)
    with pytest.raises(MultiplyError, match="share no frame"):
        protocol.select_frames(load_record(out, "reconstruction"), gt, 2)


def test_crop_box_is_grown_to_lpips_minimum() -> None:
    fg = np.zeros((96, 96), bool)
    fg[2:5, 90:94] = True
    rows, cols = protocol_views._crop_box(fg)
    assert rows.stop - rows.start == 32 and cols.stop - cols.start == 32
    assert rows.start <= 2 and rows.stop >= 5 and cols.start <= 90 and cols.stop == 96
    assert protocol_views._crop_box(np.zeros((8, 8), bool)) is None
    big = np.ones((96, 96), bool)
    assert protocol_views._crop_box(big) == (slice(0, 96), slice(0, 96))


def _synth():
    try:
        from multiply.synthetic import synth
    except ImportError:
        return None
    return synth


@pytest.mark.slow
@pytest.mark.skipif(_synth() is None, reason="multiply.synthetic.synth is not available")
def test_on_a_real_synthetic_scene(tmp_path: Path, body) -> None:
    synth = _synth()
    synth(tmp_path / "s", people=2, frames=4, size=96, seed=0)
    gt = tmp_path / "s" / "gt"
    r = evaluate(gt, gt, max_frames=2)
    _check_contract(r)
    assert r["chamfer_cm"] == 0.0 and r["v_iou"] == 1.0 and r["mpjpe_mm"] == 0.0
    assert r["seg_iou"] == 1.0

    params = np.load(gt / "body_params.npz")

    def naked(p, posed, faces):
        F = params["pose"].shape[0]
        with torch.no_grad():
            out = body(torch.from_numpy(params["shape"][p]).float().expand(F, -1).contiguous(),
                       torch.from_numpy(params["pose"][:, p]).float(),
                       torch.from_numpy(params["translation"][:, p]).float())
        return out.vertices.numpy()

    out = as_reconstruction(gt, tmp_path / "naked", vertices=naked, faces=body.faces.numpy())
    r = evaluate(out, gt, max_frames=2)
    print(f"synthetic scene, naked body vs clothed gt: chamfer {r['chamfer_cm']:.3f} cm")
    assert r["chamfer_cm"] >= 0.5


def test_contacts_on_clothed_surfaces_map_to_naked_vertices() -> None:
    naked_a = np.array([[0.0, 0, 0], [0.0, 1, 0]])
    naked_b = np.array([[0.05, 0, 0], [0.05, 1, 0]])  # 5 cm away: the naked bodies never touch
    assert len(protocol_bodies._contacts(naked_a, naked_b, None, None, seed=0)) == 0
    # Clothes 2 cm thick at y = 0 (the clothed surfaces are 1 cm apart there), none at y = 1; a
    # third, loose clothed vertex of b (a skirt's hem, 3.5 cm off b's body) touches a's vertex 1
    # but stands for no body vertex.
    clothed_a = naked_a + [[0.02, 0, 0], [0, 0, 0]]
    clothed_b = np.vstack([naked_b - [[0.02, 0, 0], [0, 0, 0]], [[0.015, 1.0, 0.0]]])
    pairs = protocol_bodies._contacts(naked_a, naked_b, clothed_a, clothed_b, seed=0)
    assert pairs.tolist() == [[0, 0]]
    # CD on the naked bodies of a perfect reconstruction is their gt distance (its floor).
    from multiply.evaluation.pose import contact_distance_mm

    assert contact_distance_mm(naked_a, naked_b, pairs) == pytest.approx(50.0)


def test_reconstruction_in_its_own_camera_frame_is_moved_and_matched_by_position(scene: Path, tmp_path: Path) -> None:
    """A raw-video run: world = its camera's frame (cameras.json with R = I, t = 0), tracks
    numbered by itself (same id strings as the gt, other people behind them). Scored in camera
    space it is the ground truth again; a wrong camera translation shows up as error."""
    from multiply.evaluation.loaders import load_cameras

    cams = load_cameras(scene / "gt" / "cameras.json")

    def to_camera(points: np.ndarray) -> np.ndarray:  # [F, ..., 3] gt world -> each frame's camera
        return np.stack([np.asarray(x, np.float64) @ cams[f].R.double().numpy().T + cams[f].t.double().numpy()
                         for f, x in enumerate(points)]).astype(np.float32)

    def write(out: Path, t: list[float]) -> Path:
        as_reconstruction(scene / "gt", out, ids=["0", "1"], people=[1, 0], vertices=lambda p, v, f: to_camera(v))
        z = dict(np.load(out / "poses.npz"))
        z["joints"], z["keypoints"] = to_camera(z["joints"]), to_camera(z["keypoints"])
        np.savez_compressed(out / "poses.npz", **z)
        own = {"K": cams[0].K.tolist(), "R": np.eye(3).tolist(), "t": t}
        (out / "cameras.json").write_text(json.dumps({"width": cams[0].width, "height": cams[0].height,
                                                      "frame_ids": list(range(FRAMES)), "frames": [own] * FRAMES}))
        (out / "report.json").write_text(json.dumps({"options": {"init_from": None}}))
        return out

    r = evaluate(write(tmp_path / "own", [0.0, 0.0, 0.0]), scene / "gt", max_frames=2)
    _check_contract(r)
    assert r["matching"] == "hungarian"
    assert [p["matched_id"] for p in r["per_person"]] == ["1", "0"]
    assert r["chamfer_cm"] == pytest.approx(0.0, abs=1e-3) and r["v_iou"] > 0.99  # float32 round trips
    assert r["mpjpe_mm"] == pytest.approx(0.0, abs=0.05)
    off = evaluate(write(tmp_path / "off", [0.0, 0.0, 0.05]), scene / "gt", max_frames=2)  # 5 cm deeper
    assert off["mpjpe_mm"] == pytest.approx(50.0, abs=0.1)
    assert off["aligned"]["mpjpe_mm"] == pytest.approx(0.0, abs=0.05)


def test_bodies_in_a_camera_frame_score_like_the_same_bodies_in_the_world(scene: Path, body, tmp_path: Path) -> None:
    """``write_bodies`` with the cameras of the frame the bodies live in (a raw-video run's
    identity camera) scores exactly like the same bodies written in the ground truth's world."""
    from multiply.body.rotations import axis_angle_to_matrix
    from multiply.evaluation.baseline import write_bodies
    from multiply.perception.fit_terms import matrix_to_axis_angle
    from multiply.training.bodies import BodyInit

    params = np.load(scene / "gt" / "body_params.npz")
    world = BodyInit(*(torch.from_numpy(params[k]) for k in ("shape", "pose", "translation")))
    cams = json.loads((scene / "gt" / "cameras.json").read_text())
    Rc, tc = torch.tensor(cams["frames"][0]["R"]), torch.tensor(cams["frames"][0]["t"])
    with torch.no_grad():
        j0 = body.rest(world.shape)[1][:, 0]  # [P, 3] root joint at rest
    pose = world.pose.clone()
    pose[:, :, 0] = matrix_to_axis_angle(Rc @ axis_angle_to_matrix(world.pose[:, :, 0]))
    translation = (j0 + world.translation) @ Rc.T + tc - j0
    camera_frame = {**cams, "frames": [{**f, "R": np.eye(3).tolist(), "t": [0.0, 0.0, 0.0]} for f in cams["frames"]]}
    (tmp_path / "cameras.json").write_text(json.dumps(camera_frame))
    a = evaluate(write_bodies(scene / "gt", tmp_path / "world", world, {}), scene / "gt")
    b = evaluate(write_bodies(scene / "gt", tmp_path / "camera", BodyInit(world.shape, pose, translation), {}, tmp_path / "cameras.json"), scene / "gt")
    assert (tmp_path / "camera" / "cameras.json").is_file() and not (tmp_path / "world" / "cameras.json").exists()
    for k in ("v_iou", "chamfer_cm", "mpjpe_mm", "seg_iou"):
        assert a[k] == pytest.approx(b[k], abs=2e-3), (k, a[k], b[k])
    assert a["v_iou"] > 0.5 and a["mpjpe_mm"] < 1.0  # the true bodies, naked against the clothed truth


def test_mesh_colours_shared_or_per_frame():
    """posed.npz colours are one [V, 3] set or one per stored frame [T, V, 3] (shaded runs);
    anything else is treated as no colours (the novel view then draws grey and says so)."""
    from multiply.evaluation.loaders import PersonMeshes

    faces = np.array([[0, 1, 2]])
    verts = np.zeros((2, 3, 3))
    shared = np.arange(9, dtype=np.uint8).reshape(3, 3)
    per_frame = np.stack([shared, shared + 100])
    frames = np.array([7, 9])
    assert np.array_equal(PersonMeshes(faces, verts, shared, frames).colors_at(9), shared)
    assert np.array_equal(PersonMeshes(faces, verts, per_frame, frames).colors_at(9), shared + 100)
    assert np.array_equal(PersonMeshes(faces, verts, per_frame, frames).colors_at(7), shared)
    assert PersonMeshes(faces, verts, per_frame[:1], frames).colors_at(9) is None  # rows != frames
    assert PersonMeshes(faces, verts, shared[:2], frames).colors_at(7) is None  # rows != vertices
    assert PersonMeshes(faces, verts, None, frames).colors_at(7) is None
