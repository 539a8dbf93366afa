"""BlazePose assets: pinned fetch, verification, and the missing-asset error."""

from __future__ import annotations

import hashlib
import io
import json
import tarfile
import zipfile
from pathlib import Path

import numpy as np
import pytest

from multiply.perception import assets as pa
from multiply.progress import MultiplyError


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_fetched_files_match_their_pins(blazepose_assets: Path) -> None:
    d = pa.blazepose_dir(blazepose_assets)
    for name, (_, sha) in pa.BLAZEPOSE_FILES.items():
        assert _sha(d / name) == sha
    assert "Apache License" in (d / "LICENSE.txt").read_text()
    assert pa.MEDIAPIPE_WHEEL_SHA256 in (d / "SOURCE.txt").read_text()
    models = pa.model_paths(blazepose_assets, verify=True)
    assert models.detector.name == "pose_detection.tflite"
    assert models.landmark.name == "pose_landmark_full.tflite"  # the default
    assert pa.model_paths(blazepose_assets, landmark="heavy", verify=True).landmark.name == "pose_landmark_heavy.tflite"
    assert pa.fetch_blazepose(blazepose_assets) == d  # valid files are kept, nothing downloaded


def test_heavy_model_matches_its_pin_and_records_its_licence(blazepose_assets: Path) -> None:
    d = pa.heavy_dir(blazepose_assets)
    for name, (_, sha) in pa.HEAVY_FILES.items():
        assert _sha(d / name) == sha
    assert json.loads((d / "package.json").read_text())["license"] == "Apache-2.0"
    source = (d / "SOURCE.txt").read_text()
    assert pa.POSE_NPM_TARBALL_SHA256 in source and "Apache" in source
    assert pa.fetch_blazepose_heavy(blazepose_assets) == d  # kept, nothing downloaded


def test_heavy_and_full_landmark_models_share_their_io(blazepose_assets: Path) -> None:
    """The heavy model is a drop-in for the full one: same input, same five outputs."""
    from multiply.perception.runtime import TFLiteModel

    full = TFLiteModel(pa.model_paths(blazepose_assets, landmark="full").landmark)
    heavy = TFLiteModel(pa.model_paths(blazepose_assets, landmark="heavy").landmark)
    x = np.random.default_rng(0).random((1, 256, 256, 3), dtype=np.float32)
    a, b = full(x), heavy(x)
    assert [o.shape for o in a] == [o.shape for o in b] == [(1, 195), (1, 1), (1, 256, 256, 1), (1, 64, 64, 39), (1, 117)]


def test_registry_lists_blazepose(blazepose_assets: Path) -> None:
    from multiply import assets

    lines = list(assets.status(blazepose_assets))
    assert any(line.startswith("blazepose: present") for line in lines)


def test_missing_models_name_the_fetch_command(tmp_path: Path) -> None:
    with pytest.raises(MultiplyError) as err:
        pa.model_paths(tmp_path)
    assert err.value.code == "missing_asset" and "multiply assets fetch" in err.value.message


def test_missing_heavy_model_alone_names_the_fetch_command(tmp_path: Path) -> None:
    """An asset directory fetched before the heavy model existed: full works, heavy says how."""
    d = pa.blazepose_dir(tmp_path)
    d.mkdir(parents=True)
    for name in pa.BLAZEPOSE_FILES:
        (d / name).write_bytes(b"x")
    assert pa.model_paths(tmp_path).landmark.name == "pose_landmark_full.tflite"
    with pytest.raises(MultiplyError) as err:
        pa.model_paths(tmp_path, landmark="heavy")
    assert err.value.code == "missing_asset" and "pose_landmark_heavy.tflite" in err.value.message
    assert "multiply assets fetch" in err.value.message


def test_unknown_landmark_model_is_an_option_error(tmp_path: Path) -> None:
    with pytest.raises(MultiplyError) as err:
        pa.model_paths(tmp_path, landmark="lite")
    assert err.value.code == "invalid_options" and "heavy" in err.value.message


def test_damaged_models_fail_verification(tmp_path: Path) -> None:
    d = pa.blazepose_dir(tmp_path)
    d.mkdir(parents=True)
    for name in pa.BLAZEPOSE_FILES:
        (d / name).write_bytes(b"not a model")
    (d / "LICENSE.txt").write_text("x")
    pa.model_paths(tmp_path, landmark="full")  # present
    with pytest.raises(MultiplyError, match="sha256"):
        pa.model_paths(tmp_path, landmark="full", verify=True)


def test_wrong_wheel_is_rejected(tmp_path: Path) -> None:
    fake = tmp_path / pa.MEDIAPIPE_WHEEL
    with zipfile.ZipFile(fake, "w") as zf:
        for member, _ in pa.BLAZEPOSE_FILES.values():
            zf.writestr(member, b"fake")
    with pytest.raises(ValueError, match="sha256"):
        pa.fetch_blazepose(tmp_path / "assets", wheel=fake)
    assert not (pa.blazepose_dir(tmp_path / "assets") / "pose_detection.tflite").exists()


def _tarball(path: Path, members: dict[str, bytes]) -> Path:
    with tarfile.open(path, "w:gz") as tf:
        for name, data in members.items():
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tf.addfile(info, io.BytesIO(data))
    return path


def test_wrong_npm_tarball_is_rejected(tmp_path: Path) -> None:
    fake = _tarball(tmp_path / pa.POSE_NPM_TARBALL, {m: b"fake" for m, _ in pa.HEAVY_FILES.values()})
    with pytest.raises(ValueError, match="sha256"):
        pa.fetch_blazepose_heavy(tmp_path / "assets", tarball=fake)
    assert not (pa.heavy_dir(tmp_path / "assets") / "pose_landmark_heavy.tflite").exists()


def test_tampered_member_is_rejected_even_in_the_pinned_layout(tmp_path: Path, monkeypatch) -> None:
    """The member's own pin is checked after the tarball's: a right tarball hash is not enough."""
    fake = _tarball(tmp_path / pa.POSE_NPM_TARBALL, {"package/pose_landmark_heavy.tflite": b"fake",
                                                     "package/package.json": b'{"license": "Apache-2.0"}'})
    monkeypatch.setattr(pa, "POSE_NPM_TARBALL_SHA256", _sha(fake))
    with pytest.raises(ValueError, match="pose_landmark_heavy.tflite has sha256"):
        pa.fetch_blazepose_heavy(tmp_path / "assets", tarball=fake)
    assert not (pa.heavy_dir(tmp_path / "assets") / "pose_landmark_heavy.tflite").exists()
