"""``multiply bench`` reuses a generated scene only when its video is today's encode."""

from __future__ import annotations

import json
from dataclasses import asdict, replace

from multiply.bench import _scene_is_current
from multiply.synthetic.writer import VideoEncoding


def _scene(root, video_encoding):
    gt = root / "gt"
    gt.mkdir(parents=True)
    (gt / "body_params.npz").write_bytes(b"")
    config = {"scene": {}} if video_encoding is None else {"scene": {}, "video_encoding": video_encoding}
    (gt / "config.json").write_text(json.dumps(config))
    return root


def test_scene_with_current_encoding_is_reused(tmp_path):
    assert _scene_is_current(_scene(tmp_path / "a", asdict(VideoEncoding())))


def test_scene_with_old_or_other_encoding_is_regenerated(tmp_path):
    assert not _scene_is_current(_scene(tmp_path / "old", None))  # written before the encoder was recorded
    assert not _scene_is_current(_scene(tmp_path / "other", asdict(replace(VideoEncoding(), crf=28))))
    assert not _scene_is_current(tmp_path / "missing")
