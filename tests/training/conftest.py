"""Shared fixtures of the training tests: one torch thread, one Anny body per module."""

from __future__ import annotations

import pytest
import torch

from multiply.body.anny_body import AnnyBody


@pytest.fixture(scope="module", autouse=True)
def _one_thread():
    """On the shared 2-core CPU, OpenMP threads waiting for each other make these small ops
    up to 30x slower under load; one thread keeps each module at a few seconds."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def body() -> AnnyBody:
    return AnnyBody()
