"""Shared fixtures: the BlazePose assets (fetched into the real cache on first use) and Anny.

The asset fixture fetches the pinned mediapipe wheel from PyPI and the pinned @mediapipe/pose
tarball from npm (the heavy landmark model) into ``$MULTIPLY_HOME/assets`` (default
``~/.cache/multiply/assets``) when the models are absent; it skips only when they are absent
*and* the registry cannot be reached.
"""

from __future__ import annotations

from pathlib import Path

import pytest

_UNREACHABLE: list[str] = []


@pytest.fixture(scope="session")
def blazepose_assets() -> Path:
    from multiply.evaluation.lpips import default_asset_dir
    from multiply.perception import assets as pa

    asset_dir = default_asset_dir()
    wanted = (
        (pa.blazepose_dir(asset_dir) / "pose_landmark_full.tflite", pa.fetch_blazepose),
        (pa.heavy_dir(asset_dir) / "pose_landmark_heavy.tflite", pa.fetch_blazepose_heavy),
    )
    for path, fetch in wanted:
        if not path.is_file() and not _UNREACHABLE:
            try:
                fetch(asset_dir, timeout=180.0)
            except ConnectionError as exc:
                _UNREACHABLE.append(str(exc))
    if _UNREACHABLE:
        pytest.skip(f"BlazePose models absent and the registry unreachable: {_UNREACHABLE[0]}")
    return asset_dir


@pytest.fixture(scope="session")
def blazepose(blazepose_assets):
    from multiply.perception.blazepose import BlazePose

    return BlazePose(blazepose_assets)


@pytest.fixture(scope="session")
def anny():
    from multiply.body.anny_body import AnnyBody

    return AnnyBody()


@pytest.fixture(scope="session")
def two_people(tmp_path_factory, anny) -> Path:
    """Two rendered people waving, 4 frames at 256 px (``multiply synth``)."""
    synthetic = pytest.importorskip("multiply.synthetic")
    out = tmp_path_factory.mktemp("two_people")
    return synthetic.synth(out, people=2, frames=4, size=256, seed=0, motion="wave", model=anny)
