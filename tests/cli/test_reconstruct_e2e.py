"""End to end through the real ``multiply`` command on a tiny generated scene: synth,
reconstruct (outputs, GLB validity with the Khronos validator), resume after SIGKILL, evaluate,
and the one-line exit-2 errors for bad input."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

from tests.perception.conftest import blazepose_assets  # noqa: F401 - fixture (fetches the models)

ROOT = Path(__file__).resolve().parents[2]
VALIDATOR = ROOT / "tools" / "gltf" / "validate.mjs"
FAST = ["--steps", "40", "--no-prompting", "--no-alternation", "--no-contact", "--quiet"]


def run(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, "-m", "multiply.cli", *args], capture_output=True, text=True, timeout=timeout, env=env)


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("scene")
    res = run("synth", str(out), "--people", "2", "--frames", "4", "--size", "96", "--seed", "1", "--motion", "handshake")
    assert res.returncode == 0, res.stderr
    return out


@pytest.fixture(scope="module")
def recon(scene: Path, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("recon")
    res = run("reconstruct", str(scene / "video.mp4"), "--out", str(out), "--init-from", str(scene / "gt"), *FAST)
    assert res.returncode == 0, res.stderr[-2000:]
    return out


@pytest.mark.slow
def test_outputs_and_glb_validity(recon: Path) -> None:
    report = json.loads((recon / "report.json").read_text())
    assert report["steps"] == 40 and len(report["people"]) == 2
    glbs = [recon / "scene.glb"] + sorted(recon.glob("people/*/canonical.glb"))
    assert len(glbs) == 3
    for path in glbs:
        loaded = trimesh.load(path)
        assert len(loaded.triangles if hasattr(loaded, "triangles") else loaded.dump(concatenate=True).triangles) > 100
    if shutil.which("node") and (VALIDATOR.parent / "node_modules").is_dir():
        res = subprocess.run(["node", str(VALIDATOR), *map(str, glbs)], capture_output=True, text=True)
        assert res.returncode == 0, res.stdout
        assert all(json.loads(line)["errors"] == 0 for line in res.stdout.splitlines())
    else:
        pytest.fail("glTF validator missing: run `make setup` (npm ci --prefix tools/gltf)")
    poses = np.load(recon / "poses.npz")
    assert poses["pose"].shape[:2] == (4, 2)
    assert len(list((recon / "masks").glob("*.png"))) == 4
    # Ground-truth masks are never re-segmented: the run's masks are its meshes' masks.
    from PIL import Image

    for png in sorted((recon / "mesh_masks").glob("*.png")):
        assert np.array_equal(np.asarray(Image.open(png)), np.asarray(Image.open(recon / "masks" / png.name)))
    assert len(list((recon / "mesh_masks").glob("*.png"))) == 4


@pytest.mark.slow
def test_evaluate_reconstruction(recon: Path, scene: Path) -> None:
    res = run("evaluate", str(recon), str(scene / "gt"), "--json", "--frames", "2")
    assert res.returncode == 0, res.stderr[-2000:]
    metrics = json.loads(res.stdout)
    assert 0.0 < metrics["v_iou"] <= 1.0 and metrics["chamfer_cm"] > 0.0


@pytest.mark.slow
def test_resume_after_sigkill(scene: Path, tmp_path: Path) -> None:
    out = tmp_path / "recon"
    args = ["reconstruct", str(scene / "video.mp4"), "--out", str(out), "--init-from", str(scene / "gt"),
            "--steps", "60", "--checkpoint-every", "10", "--no-prompting", "--no-alternation", "--no-contact", "--quiet"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "multiply.cli", *args], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 300
    while not (out / "checkpoint.pt").exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.2)
    time.sleep(0.5)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert (out / "checkpoint.pt").exists() and not (out / "report.json").exists()
    res = run(*args)
    assert res.returncode == 0, res.stderr[-2000:]
    report = json.loads((out / "report.json").read_text())
    assert report["resumed_from_step"] >= 10 and report["steps"] == 60


def test_unreadable_video_exits_2(tmp_path: Path) -> None:
    bad = tmp_path / "video.mp4"
    bad.write_bytes(b"this is not a video" * 100)
    res = run("reconstruct", str(bad), "--out", str(tmp_path / "o"), "--init-from", str(tmp_path), "--quiet")
    assert res.returncode == 2
    assert res.stderr.strip().count("\n") == 0 and "invalid_video" in res.stderr


@pytest.mark.slow
def test_frame_count_mismatch_exits_2(scene: Path, tmp_path: Path) -> None:
    import cv2

    longer = tmp_path / "long.mp4"
    cap = cv2.VideoCapture(str(scene / "video.mp4"))
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(f)
    writer = cv2.VideoWriter(str(longer), cv2.VideoWriter_fourcc(*"mp4v"), 10, (frames[0].shape[1], frames[0].shape[0]))
    for f in frames * 3:
        writer.write(f)
    writer.release()
    res = run("reconstruct", str(longer), "--out", str(tmp_path / "o"), "--init-from", str(scene / "gt"), *FAST)
    assert res.returncode == 2 and "frame counts disagree" in res.stderr


@pytest.mark.slow
def test_no_people_in_initialisation_exits_2(scene: Path, tmp_path: Path) -> None:
    gt = tmp_path / "gt"
    shutil.copytree(scene / "gt", gt)
    params = dict(np.load(gt / "body_params.npz"))
    params = {k: (v[:, :0] if k in ("pose", "translation") else v[:0] if k == "shape" else v) for k, v in params.items()}
    np.savez(gt / "body_params.npz", **params)
    res = run("reconstruct", str(scene / "video.mp4"), "--out", str(tmp_path / "o"), "--init-from", str(gt), *FAST)
    assert res.returncode == 2 and "no_people_found" in res.stderr


def test_evaluate_neither_directory_exits_2(tmp_path: Path) -> None:
    res = run("evaluate", str(tmp_path), str(tmp_path), "--json")
    assert res.returncode == 2 and res.stderr.strip().count("\n") == 0


@pytest.mark.slow
@pytest.mark.usefixtures("blazepose_assets")
def test_segmented_initial_masks_use_the_blazepose_prior(scene: Path, tmp_path: Path) -> None:
    """``--init-masks bodies``: the landmark model runs on the bodies' ROIs and its person masks
    prompt the segmenter (reported), and every person keeps a mask in every frame."""
    out = tmp_path / "segmented"
    res = run("reconstruct", str(scene / "video.mp4"), "--out", str(out), "--init-from", str(scene / "gt"),
              "--init-masks", "bodies", "--steps", "20", "--no-alternation", "--no-contact", "--quiet")
    assert res.returncode == 0, res.stderr[-2000:]
    report = json.loads((out / "report.json").read_text())
    assert report["mask_prior"].startswith("blazepose"), report["mask_prior"]
    assert report["timings_s"]["mask_prior"] > 0
    assert report["confidence"] and 0 < report["confidence"][0]["threshold"] <= 1
    # A static camera: every frame's prompts carried the background-plate cue.
    assert report["confidence"][0]["plate_frames"] == 4, report["confidence"][0]
    from PIL import Image

    ids = [np.asarray(Image.open(p)) for p in sorted((out / "masks").glob("*.png"))]
    assert len(ids) == 4 and all({1, 2} <= set(np.unique(m)) for m in ids)
    # The run's masks are the segmenter's, prompted once more by the exported meshes.
    final = report["confidence"][-1]
    assert final["source"] == "final" and final["step"] == report["steps"], final
    assert final["plate_frames"] == 4 and all(0.5 < c <= 1.0 for c in final["confidence"]), final
    mesh_ids = [np.asarray(Image.open(p)) for p in sorted((out / "mesh_masks").glob("*.png"))]
    assert len(mesh_ids) == 4 and any(not np.array_equal(a, b) for a, b in zip(ids, mesh_ids, strict=True))
