"""``multiply track VIDEO --out OUT [--people N] [--focal F]``: perception only.

Writes ``OUT/tracks.json`` (``{"num_frames": F, "people": [{"id", "frames", "boxes",
"keypoints", ...}]}``; frames index the decoded frames, ``source_frames`` maps them to the
video's frame numbers, pixel coordinates are those of the decoded frames) and
``OUT/init_bodies.npz`` (``shape`` [P, S], ``pose`` [F, P, J, 3], ``translation`` [F, P, 3],
``K`` [3, 3], ``ids`` [P], ``reprojection_px`` [F, P], ``ground`` [4]) with the bodies in the
camera frame.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from multiply.perception.fitting import fit_bodies_detailed
from multiply.perception.perceive import perceive, perception_config
from multiply.rendering.camera import Camera
from multiply.video.decode import decode


def camera_for(height: int, width: int, focal: float | None = None) -> Camera:
    """The default camera of a clip: focal ``max(H, W)`` unless given, centred principal point,
    world = camera frame."""
    return Camera.from_focal(float(focal) if focal else float(max(height, width)), width, height)


def track(video: Path, out: Path, people: int | None = None, focal: float | None = None,
          max_frames: int = 64, max_side: int = 512, assets_dir=None, body=None,
          landmark_model: str = "full") -> Path:
    """Run perception and the initial body fit on ``video``; returns the ``tracks.json`` path.

    ``focal`` is in pixels of the source video (it is scaled with the decoded frames);
    ``landmark_model`` names BlazePose's landmark model (``full`` or ``heavy``).
    """
    from multiply.body import load_body_model

    config = perception_config(landmark_model)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    decoded = decode(Path(video), max_frames, max_side)
    H, W = decoded.frames.shape[1:3]
    t1 = time.perf_counter()
    perception = perceive(decoded.frames, people, assets_dir, config=config)
    t2 = time.perf_counter()
    camera = camera_for(H, W, focal * decoded.scale if focal else None)
    fit = fit_bodies_detailed(perception, camera, body if body is not None else load_body_model("anny"))
    t3 = time.perf_counter()
    data = perception.to_json()
    data["source_frames"] = [int(i) for i in decoded.indices]
    data["scale"] = float(decoded.scale)
    data["landmark_model"] = landmark_model
    data["camera"] = camera.to_dict()
    data["reprojection_px"] = float(np.nanmean(fit.reprojection_px))
    data["timings_s"] = {"decode": t1 - t0, "perception": t2 - t1, "fit": t3 - t2}
    path = out / "tracks.json"
    path.write_text(json.dumps(data))
    np.savez(
        out / "init_bodies.npz", shape=fit.init.shape.numpy(), pose=fit.init.pose.numpy(),
        translation=fit.init.translation.numpy(), K=fit.K, ids=np.asarray(perception.ids),
        reprojection_px=fit.reprojection_px, ground=fit.ground,
    )  # fmt: skip
    return path
