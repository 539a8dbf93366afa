"""Byte-deterministic writers for the synthetic ground truth (npz, PNG, JSON, MP4).

``numpy.savez`` stamps the current time into its zip entries, so two identical runs would
differ in bytes; :func:`save_npz` writes the same ``.npz`` layout (one ``.npy`` per array,
readable by ``numpy.load``) with a fixed timestamp and a fixed entry order. PNGs go through
OpenCV (lossless, no metadata); JSON is written with a fixed key order and indentation. The
MP4 (H.264 through PyAV, :class:`VideoEncoding`) is lossy and not promised to be
byte-identical across library versions; everything else is.
"""

from __future__ import annotations

import io
import json
import zipfile
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import av
import cv2
import numpy as np

_EPOCH = (1980, 1, 1, 0, 0, 0)


def save_npz(path: Path, arrays: dict[str, np.ndarray], compress: bool = True) -> None:
    """Write ``arrays`` as an ``.npz`` whose bytes depend only on the arrays (fast deflate)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    method = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    with zipfile.ZipFile(path, "w", compression=method, allowZip64=True) as zf:
        for name, value in arrays.items():
            buffer = io.BytesIO()
            np.lib.format.write_array(buffer, np.asarray(value), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_EPOCH)
            info.external_attr = 0o644 << 16
            zf.writestr(
                info, buffer.getvalue(), compress_type=method, compresslevel=1 if compress else None
            )


def save_json(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=1) + "\n")


def save_png(path: Path, image: np.ndarray) -> None:
    """Write an RGB [H, W, 3] or single-channel [H, W] uint8 image losslessly."""
    path.parent.mkdir(parents=True, exist_ok=True)
    data = image[..., ::-1] if image.ndim == 3 else image
    if not cv2.imwrite(str(path), np.ascontiguousarray(data)):
        raise OSError(f"could not write {path}")


@dataclass
class VideoEncoding:
    """How ``video.mp4`` is compressed: H.264 (``libx264`` in PyAV's wheel) at full chroma
    resolution, constant quality.

    Why not OpenCV's ``mp4v`` (the encoder until session 14): at 256 px its 4:2:0 chroma is
    128 px, and the hug's video came out at 30.2 dB against the lossless frames. A user's clip is
    4:2:0 H.264 at 540p-1080p that the pipeline downscales to 256-512 px, which leaves its chroma
    at full resolution at the working size and averages its artefacts away (the clips in
    ``data/videos`` carry 1.25-2.6 bits per 256-px working pixel). 4:4:4 at CRF 18 gives 39.5 dB
    at 0.43 bits per pixel on the hug, fewer bits than any of those clips
    (docs/segmentation.md, *What the video's compression costs*). One thread keeps x264's
    output independent of the machine.
    """

    codec: str = "libx264"
    pix_fmt: str = "yuv444p"
    crf: int = 18  # x264 constant-rate factor: lower is better quality, 0 lossless
    preset: str = "medium"


def save_video(path: Path, frames: np.ndarray, fps: float, encoding: VideoEncoding | None = None) -> None:
    """Write RGB frames [F, H, W, 3] uint8 as an MP4 with ``encoding`` (default :class:`VideoEncoding`)."""
    enc = encoding or VideoEncoding()
    path.parent.mkdir(parents=True, exist_ok=True)
    _, H, W, _ = frames.shape
    rate = Fraction(fps).limit_denominator(1001)
    # "bitexact": no creation time or library version in the file, so equal frames give equal bytes.
    with av.open(str(path), "w", format="mp4", options={"fflags": "+bitexact"}) as container:
        stream = container.add_stream(enc.codec, rate=rate)
        stream.width, stream.height, stream.pix_fmt = W, H, enc.pix_fmt
        stream.options = {"crf": str(enc.crf), "preset": enc.preset, "threads": "1"}
        for frame in frames:
            image = av.VideoFrame.from_ndarray(np.ascontiguousarray(frame, dtype=np.uint8), format="rgb24")
            container.mux(stream.encode(image))
        container.mux(stream.encode())  # flush the encoder's delayed frames
