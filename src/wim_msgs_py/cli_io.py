"""What every command-line entry point shares: defaults in ``--help``, a quiet end
when the reader of its output goes away (``wim-estimate ... | head``), and strict JSON
for the benchmarks' ``--json`` (`json_text`)."""

from __future__ import annotations

import argparse
import functools
import json
import math
import os
import sys
from collections.abc import Callable
from typing import Any, TypeVar

F = TypeVar("F", bound=Callable[..., int])


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Every option's default in ``--help`` (an option without help text gets one that
    is its default; flags and unset options show none); descriptions keep their breaks."""

    @staticmethod
    def _shows_default(action: argparse.Action) -> bool:
        default = action.default
        return bool(action.option_strings) and not (
            default is None or default is False or default in ("", argparse.SUPPRESS)
            or default == [])

    def _format_action(self, action: argparse.Action) -> str:
        if action.help is None and self._shows_default(action):
            action.help = "(default: %(default)s)"
        return super()._format_action(action)

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if "%(default)" in text or not self._shows_default(action):
            return text
        return f"{text} (default: %(default)s)"


def pipe_safe(main: F) -> F:
    """``main`` that ends quietly, exit 0, when stdout is a pipe closed by its reader
    (``| head``): no BrokenPipeError traceback, and no second one when Python flushes
    stdout at exit (stdout is pointed at /dev/null, as the Python docs advise)."""

    @functools.wraps(main)
    def wrapped(*args: object, **kwargs: object) -> int:
        try:
            code = main(*args, **kwargs)
            sys.stdout.flush()
            return code
        except BrokenPipeError:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            return 0

    return wrapped  # type: ignore[return-value]


def _strict(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _strict(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_strict(v) for v in value]
    return value


def json_text(doc: Any, indent: int | None = None) -> str:
    """``doc`` as strict JSON (RFC 8259): a figure that is not defined (NaN, an
    infinity: no samples in a case, an estimator that did not run) is ``null``, as
    ``jq`` and every JSON parser expect, never the bare ``NaN`` Python writes.

    Example
    -------
    >>> json_text({"p95": float("nan"), "n": [1, float("inf")]})
    '{"p95": null, "n": [1, null]}'
    """
    return json.dumps(_strict(doc), indent=indent, allow_nan=False)
