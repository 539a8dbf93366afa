"""Peak memory of one run, not of whichever process happens to run it.

``getrusage``'s ``ru_maxrss`` and ``torch.cuda.max_memory_allocated`` are high-water marks of
the whole process. A process that runs several reconstructions one after another (the
benchmark's cases, a ``--pool=solo`` worker; the production prefork worker starts a fresh
child per job) would, without a reset, report the largest run seen so far in every later
run's ``report.json``. :meth:`PeakMemory.start`
resets both marks when the run begins; :meth:`PeakMemory.read` reports them with their scope:
``"run"`` when the reset worked, ``"process"`` where it cannot be done (no writable
``/proc/self/clear_refs``: not Linux, or a locked-down container), so a reader knows which
figure they have. Two runs at once in one process would share the marks; the CLI, the Celery
worker (one task at a time per process) and the benchmark never do that.
"""

from __future__ import annotations

import resource
from dataclasses import dataclass
from pathlib import Path

import torch

CLEAR_REFS = Path("/proc/self/clear_refs")
STATUS = Path("/proc/self/status")


def reset_peak_rss() -> bool:
    """Reset this process's resident-set high-water mark (Linux ``clear_refs`` value 5, which
    resets ``VmHWM`` and with it ``ru_maxrss``). False where the kernel does not allow it."""
    try:
        CLEAR_REFS.write_text("5")
    except OSError:
        return False
    return True


def peak_rss_mb() -> float:
    """The resident-set high-water mark in MiB (``VmHWM``; ``ru_maxrss`` where there is no
    ``/proc``)."""
    try:
        for line in STATUS.read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux


@dataclass
class PeakMemory:
    """High-water marks of host and GPU memory since :meth:`start`."""

    device: torch.device
    scope: str  # "run": reset when the run started; "process": since the process started

    @classmethod
    def start(cls, device: torch.device) -> PeakMemory:
        scope = "run" if reset_peak_rss() else "process"
        if device.type == "cuda":
            torch.cuda.reset_peak_memory_stats(device)
        return cls(device, scope)

    def read(self) -> dict[str, float | str | None]:
        """``peak_rss_mb``, ``peak_cuda_mb`` (None off the GPU) and ``peak_memory_scope``."""
        cuda = torch.cuda.max_memory_allocated(self.device) / 2**20 if self.device.type == "cuda" else None
        return {"peak_rss_mb": peak_rss_mb(), "peak_cuda_mb": cuda, "peak_memory_scope": self.scope}
