"""docs/benchmarks.md is rendered from the results rows only: every row and metric appears."""

from __future__ import annotations

from multiply.bench import METRICS, render_table


def _row(method: str, v_iou: float, note: str | None = None) -> dict:
    row = {"scene": "2p_hug", "method": method, "metrics": {k: None for k in METRICS}, "wall_s": 12.5,
           "peak_rss_mb": 900.0, "timings_s": {"optimise": 10.0}, "stage_seconds": {"joint": 9.0}}
    row["metrics"]["v_iou"] = v_iou
    if note:
        row["note"] = note
    return row


def test_table_has_every_row_metric_and_note():
    table = render_table([_row("initial bodies", 0.4321), _row("(a) engine", 0.7254, note="older engine")])
    lines = table.splitlines()
    header = next(line for line in lines if line.startswith("| scene"))
    assert all(k in header for k in METRICS)
    assert any(line.startswith("| 2p_hug | initial bodies | 0.432 |") for line in lines)
    assert any(line.startswith("| 2p_hug | (a) engine (older engine) | 0.725 |") for line in lines)
    assert "optimise 10, joint 9" in table
