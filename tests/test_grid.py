"""The sample grid of a block stream: window bounds judged on the integer-ns stamps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from wim_estimator.grid import first_index_at, grid_index, grid_stamp


@pytest.mark.parametrize("rate_hz", [20.0, 1000.0, 3000.0, 10_000.0, 1234.5])
def test_first_index_at_is_the_first_sample_stamped_at_or_after(rate_hz):
    rng = np.random.default_rng(int(rate_hz))
    grid0_ns = 1_767_225_600_123_456_789
    period_ns = 1e9 / rate_hz
    for _ in range(2000):
        stamp_ns = grid0_ns + int(rng.integers(-10**10, 10**11))
        k = first_index_at(stamp_ns, grid0_ns, rate_hz)
        # the definition, checked directly on the stamps a reader sees
        assert grid_stamp(k, grid0_ns, rate_hz) >= stamp_ns
        assert grid_stamp(k - 1, grid0_ns, rate_hz) < stamp_ns
        assert abs(k - (stamp_ns - grid0_ns) / period_ns) < 1.0 + 1e-9


@pytest.mark.parametrize("rate_hz", [1000.0, 3000.0, 10_000.0])
def test_a_window_starting_on_a_sample_keeps_that_sample(rate_hz):
    # A float ceil of (stamp - grid0) * rate * 1e-9 lands a hair above the integer for
    # many on-grid stamps (k = 15, 29, 30 ... at 1 kHz) and dropped the first sample.
    on_grid = [grid_stamp(k, 0, rate_hz) for k in range(1, 5000)]
    dropped = sum(math.ceil(s * rate_hz * 1e-9) != k for k, s in enumerate(on_grid, 1))
    assert dropped > 0  # the old rule's failure is real at this rate
    assert all(first_index_at(s, 0, rate_hz) == k for k, s in enumerate(on_grid, 1))
    assert all(grid_index(s, 0, rate_hz) == k for k, s in enumerate(on_grid, 1))
