"""Promptable instance segmentation (MultiPly sec. 3.3, progressive prompts).

``make_segmenter("prompted")`` (the offline default: GrabCut refinement of mesh-mask, prior and
point prompts) or ``make_segmenter("sam-onnx", encoder=..., decoder=...)`` (SAM / MobileSAM /
SAM 2 ONNX exports). :func:`segment_people` segments every person of a frame and makes the masks
disjoint by mesh depth (and, with a :class:`ContactLineConfig`, moves the lines where people meet
onto colour evidence, :func:`refine_contact_lines`); :func:`prompts_from_meshes` builds the prompts
from rendered meshes.
See ``docs/segmentation.md``.
"""

from __future__ import annotations

from dataclasses import fields

from multiply.progress import MultiplyError
from multiply.segmentation.base import Prompts, Segmentation, Segmenter
from multiply.segmentation.contact_lines import ContactLineConfig, refine_contact_lines
from multiply.segmentation.multi import prompts_from_meshes, resolve_overlaps, segment_people
from multiply.segmentation.prompted import PromptedConfig, PromptedSegmenter

__all__ = [
    "Prompts",
    "Segmentation",
    "Segmenter",
    "PromptedConfig",
    "PromptedSegmenter",
    "SamOnnxConfig",
    "SamOnnxSegmenter",
    "make_segmenter",
    "segment_people",
    "resolve_overlaps",
    "prompts_from_meshes",
    "ContactLineConfig",
    "refine_contact_lines",
    "SEGMENTERS",
]

SEGMENTERS = ("prompted", "sam-onnx")
_ALIASES = {"sam_onnx": "sam-onnx", "sam": "sam-onnx", "grabcut": "prompted"}


def __getattr__(name: str):  # lazy: sam_onnx pulls in onnxruntime only when used
    if name in ("SamOnnxConfig", "SamOnnxSegmenter"):
        from multiply.segmentation import sam_onnx

        return getattr(sam_onnx, name)
    raise AttributeError(name)


def make_segmenter(name: str = "prompted", **settings: object) -> Segmenter:
    """Build a segmenter by name; ``settings`` are the fields of its config dataclass
    (:class:`PromptedConfig` or :class:`SamOnnxConfig`). Unknown names or settings raise
    ``MultiplyError("invalid_options")``; sam-onnx without model files raises ``missing_asset``."""
    key = _ALIASES.get(str(name).lower(), str(name).lower())
    if key == "prompted":
        config_cls, build = PromptedConfig, PromptedSegmenter
    elif key == "sam-onnx":
        from multiply.segmentation.sam_onnx import SamOnnxConfig, SamOnnxSegmenter

        config_cls, build = SamOnnxConfig, SamOnnxSegmenter
    else:
        raise MultiplyError(
            "invalid_options", f"unknown segmenter {name!r}; choose one of {', '.join(SEGMENTERS)}"
        )
    known = {f.name for f in fields(config_cls)}
    unknown = sorted(set(settings) - known)
    if unknown:
        raise MultiplyError(
            "invalid_options",
            f"unknown {key} settings {unknown}; known: {', '.join(sorted(known))}",
        )
    return build(config_cls(**settings))
