"""Request and response models (pydantic v2) of the HTTP API.

:class:`JobOptions` mirrors the library's ``ReconstructOptions`` field for field (the worker
builds it with ``ReconstructOptions(**options)``), so unknown fields are refused here with
``400 invalid_options`` rather than failing later in the worker.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

JobState = Literal["queued", "running", "succeeded", "failed", "canceled"]


class JobOptions(BaseModel):
    """Reconstruction options (the ``options`` form field, a JSON object)."""

    model_config = ConfigDict(extra="forbid")

    preset: Literal["preview", "standard", "quality"] = Field(
        "preview", description="Speed/quality preset."
    )
    people: int | None = Field(None, ge=1, le=16, description="Number of people; None: detect.")
    focal: float | None = Field(None, gt=0, lt=1e5, description="Focal length in pixels.")
    segmenter: Literal["prompted", "sam-onnx"] = Field("prompted", description="Segmenter.")
    landmark_model: Literal["full", "heavy"] = Field(
        "full", description="BlazePose landmark model for perception (heavy: people in contact, 2-3x slower)."
    )
    device: Literal["auto", "cpu", "cuda"] = Field(
        "auto", description="Compute device; cuda routes the job to the GPU queue."
    )
    precision: Literal["fp32", "bf16"] = Field(
        "fp32", description="Field decoders' precision while training (bf16: GPU tensor cores)."
    )
    seed: int = Field(0, ge=0, le=2**31 - 1, description="Random seed.")
    posed_meshes: bool = Field(False, description="Also export one posed mesh per frame.")
    steps: int | None = Field(
        None, ge=1, le=1_000_000, description="Override the preset's optimisation step count."
    )


class ErrorInfo(BaseModel):
    """What went wrong (``code`` is stable, ``message`` is for people)."""

    code: str
    message: str


class ErrorResponse(BaseModel):
    """Body of every error response."""

    error: ErrorInfo


class VideoSummary(BaseModel):
    """The uploaded video as probed."""

    filename: str | None = None
    size_bytes: int
    container: str
    frames: int
    fps: float
    duration_s: float
    width: int
    height: int


class PersonSummary(BaseModel):
    """One reconstructed person and where to download it."""

    id: str
    mesh_url: str | None
    frames: int = Field(description="Number of posed per-frame meshes.")
    frames_url: str | None = Field(None, description="Template; replace {k} by a frame index.")
    frame_indices: list[int] = Field(default_factory=list)
    info: dict[str, Any] = Field(default_factory=dict, description="From report.json, if any.")


class Job(BaseModel):
    """A reconstruction job."""

    id: str
    state: JobState
    stage: str | None = None
    step: int | None = None
    total: int | None = None
    progress: float = Field(ge=0.0, le=1.0)
    queue_position: int | None = Field(None, description="1 = next to start; only while queued.")
    eta_s: float | None = None
    metrics: dict[str, Any] = Field(default_factory=dict)
    options: dict[str, Any]
    video: VideoSummary | None = None
    people: list[PersonSummary] = Field(default_factory=list)
    error: ErrorInfo | None = None
    cancel_requested: bool = False
    attempts: int = 0
    links: dict[str, str] = Field(default_factory=dict)
    created_at: str
    started_at: str | None = None
    finished_at: str | None = None
    heartbeat_at: str | None = None
    expires_at: str | None = None


class JobList(BaseModel):
    """One page of the caller's jobs, newest first."""

    jobs: list[Job]
    next_cursor: str | None = Field(None, description="Pass as ?cursor= for the next page.")


class PeopleList(BaseModel):
    """People of a finished job."""

    job_id: str
    people: list[PersonSummary]


class FileEntry(BaseModel):
    """One file in a job's output."""

    path: str
    size_bytes: int
    url: str


class FileList(BaseModel):
    """All downloadable files of a job."""

    job_id: str
    files: list[FileEntry]


class Health(BaseModel):
    """Liveness / readiness answer."""

    status: str
    checks: dict[str, Any] = Field(default_factory=dict)
