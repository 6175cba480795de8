"""Blocks of samples held on one grid of a stream's rate: what the passage buffer
(load cells) and the strain buffer (impact channels) both keep.

The grid of a stream starts at the stamp of its first block, ``grid0_ns``, and
sample ``k`` sits at `grid_stamp` ``grid0_ns + round(k * 1e9 / rate_hz)`` (ns): the
stamps on the wire are integer ns, so a rate whose period is not a whole number of
ns puts the samples up to 0.5 ns off the exact grid, and a window's bounds are
judged against these rounded stamps, in integers, never by a float ``ceil`` (which
puts an exact ``1e-9`` product a hair above its integer and drops a first sample).

A held block is ``(k0, data)``: grid index of its first sample and an array
(n_channels, n_samples). Pure functions, no state.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

__all__ = ["first_index_at", "grid_index", "grid_stamp", "overlaps", "paste"]


def grid_stamp(k: int, grid0_ns: int, rate_hz: float) -> int:
    """Stamp of grid sample ``k`` (ns)."""
    return grid0_ns + round(k * 1e9 / rate_hz)


def grid_index(stamp_ns: int, grid0_ns: int, rate_hz: float) -> int:
    """The grid sample nearest ``stamp_ns`` (a block's first sample)."""
    return round((stamp_ns - grid0_ns) * rate_hz * 1e-9)


def first_index_at(stamp_ns: int, grid0_ns: int, rate_hz: float) -> int:
    """The first grid sample whose `grid_stamp` is at or after ``stamp_ns``.

    Example
    -------
    >>> first_index_at(3_000_000, 0, 1000.0), first_index_at(3_000_001, 0, 1000.0)
    (3, 4)
    >>> first_index_at(333_333, 0, 3000.0)  # sample 1 is stamped 333,333 ns
    1
    """
    k = math.ceil((stamp_ns - grid0_ns) * rate_hz * 1e-9)
    while grid_stamp(k - 1, grid0_ns, rate_hz) >= stamp_ns:
        k -= 1
    while grid_stamp(k, grid0_ns, rate_hz) < stamp_ns:
        k += 1
    return k


def overlaps(blocks: Iterable[tuple[int, np.ndarray]], k0: int, n: int) -> bool:
    """Whether grid samples [k0, k0 + n) overlap any of ``blocks`` (a repeated block)."""
    return any(k0 < kb + b.shape[1] and kb < k0 + n for kb, b in blocks)


def paste(blocks: Iterable[tuple[int, np.ndarray]], k_a: int, out: np.ndarray) -> np.ndarray:
    """Copy the samples of ``blocks`` that fall in [k_a, k_a + n) into ``out``
    (n_channels, n), in place; the covered mask, array (n,) of bool."""
    n = out.shape[1]
    covered = np.zeros(n, dtype=bool)
    for k0, block in blocks:
        lo, hi = max(k0, k_a), min(k0 + block.shape[1], k_a + n)
        if lo < hi:
            out[:, lo - k_a:hi - k_a] = block[:, lo - k0:hi - k0]
            covered[lo - k_a:hi - k_a] = True
    return covered
