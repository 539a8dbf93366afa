"""End to end on rendered people: BlazePose finds, tracks and fits them; ``track`` writes files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from multiply.progress import MultiplyError


def test_two_rendered_people_are_found(two_people: Path, blazepose) -> None:
    from multiply.perception import perceive
    from multiply.synthetic import load_ground_truth
    from multiply.video.decode import decode

    frames = decode(two_people / "video.mp4").frames
    per = perceive(frames, model=blazepose)
    assert per.num_people == 2 and per.observed.all()
    assert per.keypoints.shape == (4, 2, 17, 3) and per.masks.shape == (4, 2, 256, 256)
    gt = load_ground_truth(two_people)
    gt2, ids = gt.keypoints.coco2d, gt.main.masks()
    for p in range(2):
        err = [np.median(np.linalg.norm(per.keypoints[:, p, :, :2] - gt2[:, q], axis=-1)) for q in range(2)]
        q = int(np.argmin(err))
        assert err[q] < 8.0, err  # pixels
        inside = (per.masks[:, p] * (ids == q + 1)).sum() / per.masks[:, p].sum()
        assert inside > 0.7  # the mask prior is mostly on its own person
    assert len({int(np.argmin([np.median(np.linalg.norm(per.keypoints[:, p, :, :2] - gt2[:, q], axis=-1)) for q in range(2)])) for p in range(2)}) == 2
    one = perceive(frames, people=1, model=blazepose)
    assert one.num_people == 1


def test_empty_video_has_no_people(blazepose) -> None:
    from multiply.perception import perceive

    frames = np.full((3, 128, 160, 3), 90, np.uint8)
    with pytest.raises(MultiplyError) as err:
        perceive(frames, model=blazepose)
    assert err.value.code == "no_people_found"
    with pytest.raises(MultiplyError) as err:
        perceive(frames[..., 0], model=blazepose)
    assert err.value.code == "invalid_input"


def test_track_writes_the_contract(two_people: Path, tmp_path: Path, blazepose_assets, anny) -> None:
    from multiply.perception import track

    path = track(two_people / "video.mp4", tmp_path / "out", people=2, assets_dir=blazepose_assets, body=anny)
    data = json.loads(path.read_text())
    assert data["num_frames"] == 4 and len(data["people"]) == 2
    for person in data["people"]:
        assert set(person) >= {"id", "frames", "boxes", "keypoints"}
        assert len(person["frames"]) == len(person["boxes"]) == len(person["keypoints"]) == 4
        assert np.asarray(person["keypoints"]).shape == (4, 17, 3)
    with np.load(tmp_path / "out" / "init_bodies.npz") as z:
        assert z["shape"].shape == (2, 6) and z["pose"].shape == (4, 2, 21, 3)
        assert z["translation"].shape == (4, 2, 3) and np.allclose(z["K"][0, 0], 256.0)
        assert np.nanmean(z["reprojection_px"]) < 10.0
        assert (z["translation"][..., 2] > 0.5).all()  # in front of the camera


def test_track_runs_the_named_landmark_model(two_people: Path, tmp_path: Path, blazepose_assets, anny) -> None:
    """``landmark_model`` reaches BlazePose: the heavy model (a different network) reads the same
    two people, to keypoints that differ from the full model's; a name that is no model is an
    option error raised before anything is written."""
    from multiply.perception import track

    paths = {m: track(two_people / "video.mp4", tmp_path / m, people=2, assets_dir=blazepose_assets, body=anny,
                      landmark_model=m) for m in ("full", "heavy")}
    data = {m: json.loads(p.read_text()) for m, p in paths.items()}
    assert data["heavy"]["landmark_model"] == "heavy" and data["full"]["landmark_model"] == "full"
    assert len(data["heavy"]["people"]) == 2
    kp = {m: np.array([p["keypoints"] for p in sorted(d["people"], key=lambda p: p["boxes"][0][0])]) for m, d in data.items()}
    gap = np.abs(kp["heavy"][..., :2] - kp["full"][..., :2])
    assert 0.0 < np.median(gap) < 5.0  # another model, reading the same people
    with pytest.raises(MultiplyError) as err:
        track(two_people / "video.mp4", tmp_path / "bad", landmark_model="huge", assets_dir=blazepose_assets, body=anny)
    assert err.value.code == "invalid_options" and "huge" in err.value.message and "heavy" in err.value.message
    assert not (tmp_path / "bad").exists()


def test_landmark_choices_of_the_command_line_are_the_models() -> None:
    from multiply.cli import LANDMARK_CHOICES
    from multiply.perception.assets import LANDMARK_MODELS
    from service.schemas import JobOptions

    assert set(LANDMARK_CHOICES) == set(LANDMARK_MODELS)
    assert set(JobOptions.model_fields["landmark_model"].annotation.__args__) == set(LANDMARK_MODELS)


def test_reconstruct_refuses_an_unknown_landmark_model_before_reading_the_video(tmp_path: Path) -> None:
    from multiply.pipeline import ReconstructOptions, reconstruct

    with pytest.raises(MultiplyError) as err:
        reconstruct(tmp_path / "missing.mp4", tmp_path / "out", ReconstructOptions(landmark_model="huge"))
    assert err.value.code == "invalid_options" and "huge" in err.value.message
    assert not (tmp_path / "out").exists()
