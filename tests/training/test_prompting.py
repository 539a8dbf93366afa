"""Confidence threshold of the confidence-guided alternation (paper sec. 3.4)."""

from __future__ import annotations

import pytest

from multiply.training.prompting import confidence_threshold


def test_median_threshold_marks_half_the_frames_unreliable():
    conf = [0.6, 0.85, 0.9, 0.95]
    t = confidence_threshold(conf)
    assert t == pytest.approx(0.875)
    assert sum(c >= t for c in conf) == 2


def test_reliable_iou_caps_the_median():
    conf = [0.6, 0.85, 0.9, 0.95]
    t = confidence_threshold(conf, reliable_iou=0.8)
    assert t == pytest.approx(0.8)
    assert [c >= t for c in conf] == [False, True, True, True]  # only the outlier frame is frozen
    # A cap above the median changes nothing.
    assert confidence_threshold(conf, reliable_iou=0.99) == pytest.approx(0.875)
