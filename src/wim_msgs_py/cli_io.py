"""What every command-line entry point shares: defaults in ``--help``, and a quiet end
when the reader of its output goes away (``wim-estimate ... | head``)."""

from __future__ import annotations

import argparse
import functools
import os
import sys
from collections.abc import Callable
from typing import TypeVar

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
