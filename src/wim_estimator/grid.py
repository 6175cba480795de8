"""Blocks of samples held on one grid of a stream's rate: what the passage buffer
(load cells) and the strain buffer (impact channels) both keep.

A held block is ``(k0, data)``: grid index of its first sample and an array
(n_channels, n_samples). Pure functions, no state.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

__all__ = ["overlaps", "paste"]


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
