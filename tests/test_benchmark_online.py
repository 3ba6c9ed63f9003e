"""The onboard benchmark's reading of repeated runs (benchmarks/online.py)."""

import numpy as np
import pytest

from benchmarks.online import keyframe_minimum


def test_the_keyframe_minimum_takes_each_keyframes_least_cost_over_the_runs():
    # keyframe 2 is slow in the first run and keyframe 0 in the second: neither is slow in both
    runs = [[1.0, 5.0, 30.0, 2.0], [20.0, 4.0, 3.0, 2.5, 7.0]]
    least = keyframe_minimum(runs)
    assert least["keyframes"] == 4          # the keyframes every run has
    assert least["max_ms"] == 4.0           # [1, 4, 3, 2]: no run's outlier survives
    assert least["median_ms"] == pytest.approx(2.5)
    assert least["p99_ms"] == pytest.approx(np.percentile([1.0, 4.0, 3.0, 2.0], 99))
