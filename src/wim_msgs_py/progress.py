"""Progress bars (tqdm) for the long steps, shown only where someone is watching.

Off by default: a library call, a node or a test prints nothing. A command turns
them on with ``enable(not args.quiet)``; they show then only when stderr is a
terminal (``WIM_PROGRESS=1``: on any stderr; ``0``: never). ``--quiet`` always wins.

``steps(iterable, label)`` wraps a loop; ``fraction(label)`` is a callback taking
the fraction done (0..1), for code that reports progress that way.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Iterable, Iterator
from typing import TypeVar

T = TypeVar("T")
_STATE = {"enabled": False}


def enable(on: bool = True) -> None:
    """Show progress bars from now on (when stderr is a terminal)."""
    _STATE["enabled"] = on


def shown() -> bool:
    """Whether bars are drawn now."""
    forced = os.environ.get("WIM_PROGRESS", "")
    if not _STATE["enabled"] or forced == "0":
        return False
    return forced == "1" or sys.stderr.isatty()


def steps(iterable: Iterable[T], label: str, total: int | None = None) -> Iterator[T]:
    """``iterable`` with a progress bar named ``label`` when bars are shown."""
    if not shown():
        yield from iterable
        return
    from tqdm import tqdm

    yield from tqdm(iterable, desc=label, total=total, file=sys.stderr, leave=True,
                    dynamic_ncols=True)


def fraction(label: str) -> Callable[[float], None] | None:
    """A callback ``f(done)`` (0..1) drawing a bar, or None when bars are not shown."""
    if not shown():
        return None
    from tqdm import tqdm

    bar = tqdm(total=1000, desc=label, file=sys.stderr, leave=True, dynamic_ncols=True,
               bar_format="{desc}: {percentage:3.0f}%|{bar}| {elapsed}<{remaining}")

    def update(done: float) -> None:
        n = round(1000 * min(max(done, 0.0), 1.0))
        bar.update(n - bar.n)
        if n >= 1000:
            bar.close()

    return update
