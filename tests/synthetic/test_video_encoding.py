"""The synthetic video's encoder: H.264 at full chroma resolution, read back by the pipeline's decoder."""

from __future__ import annotations

import time

import numpy as np
import pytest

from multiply.synthetic.writer import VideoEncoding, save_video
from multiply.video.decode import decode, probe


def _frames(F: int = 6, H: int = 64, W: int = 96) -> np.ndarray:
    """A moving smooth gradient with a block of one-pixel red/green columns: the columns need
    full chroma resolution (4:2:0 averages each pair of them to the same hue)."""
    y, x = np.mgrid[0:H, 0:W].astype(np.float32)
    frames = []
    for f in range(F):
        img = np.stack([(x + 4 * f) / W, y / H, 0.5 + 0.3 * np.sin((x + y + 3 * f) / 9.0)], -1)
        img = (np.clip(img, 0, 1) * 255).astype(np.uint8)
        stripes = np.zeros((24, 32, 3), np.uint8)
        stripes[:, 0::2] = (200, 40, 40)
        stripes[:, 1::2] = (40, 200, 40)
        img[20:44, 32:64] = stripes
        frames.append(img)
    return np.stack(frames)


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float(10 * np.log10(255.0**2 / mse))


def test_h264_444_round_trip_keeps_frames_size_rate_and_chroma(tmp_path):
    frames = _frames()
    path = tmp_path / "video.mp4"
    save_video(path, frames, fps=10.0)
    info = probe(path)
    assert (info.frames, info.width, info.height) == (6, 96, 64)
    assert info.fps == pytest.approx(10.0)
    decoded = decode(path, max_frames=100, max_side=10_000).frames
    assert decoded.shape == frames.shape
    assert _psnr(decoded, frames) > 36.0
    # Full chroma: each stripe column keeps its own hue (4:2:0 gives each pair of columns the
    # same red-green balance: measured, no column passes then, and the block's mean error is
    # 61 grey levels against 2.8).
    block = decoded[:, 22:42, 34:62].astype(np.int32)
    red_minus_green = block[..., 0] - block[..., 1]
    assert (red_minus_green[:, :, 0::2] > 100).mean() > 0.95
    assert (red_minus_green[:, :, 1::2] < -100).mean() > 0.95


def test_420_loses_the_stripes_444_keeps(tmp_path):
    """The reason for 4:4:4: the same frames through 4:2:0 lose the one-pixel hue changes."""
    frames = _frames()
    errors = {}
    for pix_fmt in ("yuv444p", "yuv420p"):
        path = tmp_path / f"{pix_fmt}.mp4"
        save_video(path, frames, fps=10.0, encoding=VideoEncoding(pix_fmt=pix_fmt))
        decoded = decode(path, max_frames=100, max_side=10_000).frames
        errors[pix_fmt] = np.abs(decoded[:, 20:44, 32:64].astype(np.int32) - frames[:, 20:44, 32:64]).mean()
    assert errors["yuv420p"] > 5 * errors["yuv444p"]


def test_same_frames_same_bytes(tmp_path):
    frames = _frames(F=4)
    save_video(tmp_path / "a.mp4", frames, fps=10.0)
    time.sleep(1.1)  # the MP4 header would hold the creation time, in seconds
    save_video(tmp_path / "b.mp4", frames, fps=10.0)
    assert (tmp_path / "a.mp4").read_bytes() == (tmp_path / "b.mp4").read_bytes()
