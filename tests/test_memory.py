"""Peak memory is the run's, not the process's (multiply.memory)."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import torch

from multiply.memory import PeakMemory, peak_rss_mb


def test_peak_is_reset_at_the_start_of_a_run():
    # In a fresh interpreter (this one's mark holds whatever the suite allocated before): touch
    # 400 MiB, free it, start a run, touch 60 MiB. The run's peak must not include the 400.
    code = textwrap.dedent("""
        import json, numpy as np, torch
        from multiply.memory import PeakMemory, peak_rss_mb
        big = np.ones(400 * 2**20 // 8); del big
        before = peak_rss_mb()
        memory = PeakMemory.start(torch.device("cpu"))
        small = np.ones(60 * 2**20 // 8)
        print(json.dumps({"before": before, **memory.read()}))
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    import json

    r = json.loads(out.strip().splitlines()[-1])
    assert r["before"] > 400
    assert r["peak_cuda_mb"] is None
    if r["peak_memory_scope"] == "run":
        assert 60 < r["peak_rss_mb"] < r["before"] - 300
    else:  # no writable /proc/self/clear_refs: the process's mark, said so
        assert r["peak_rss_mb"] >= r["before"]


def test_read_reports_the_current_process():
    memory = PeakMemory.start(torch.device("cpu"))
    r = memory.read()
    assert r["peak_memory_scope"] in ("run", "process")
    assert r["peak_rss_mb"] > 10 and abs(r["peak_rss_mb"] - peak_rss_mb()) < 50
