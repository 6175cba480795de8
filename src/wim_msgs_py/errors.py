"""Errors of the contract: each names the field or topic and what was wrong."""

from __future__ import annotations


class WimError(Exception):
    """Base of every error the WIM packages raise on purpose."""


class RecordError(WimError, ValueError):
    """A record or message whose content does not fit the contract.

    ``field`` is the dotted path of the offending field (or the topic name),
    ``reason`` says what was wrong with it.
    """

    def __init__(self, field: str, reason: str) -> None:
        super().__init__(f"{field}: {reason}")
        self.field = field
        self.reason = reason
