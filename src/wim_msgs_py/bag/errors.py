"""Errors of bag I/O: each names the file and says what was wrong and what was readable."""

from __future__ import annotations

from wim_msgs_py.errors import RecordError, WimError


class BagError(WimError):
    """Base of every error the bag package raises on purpose."""


class BagFormatError(BagError, RecordError):
    """Bad input to the writer or a malformed ``metadata.yaml``: names the field path."""


class TypeDefinitionError(BagError, LookupError):
    """A message type whose ``.msg`` definition or type hash cannot be found."""


class BagCorruptError(BagError):
    """A truncated or corrupt ``.mcap`` file.

    ``path`` is the file, ``reason`` what is wrong, and the counts say how much
    of it was readable: ``readable_chunks`` complete chunks holding
    ``readable_messages`` messages in the first ``readable_bytes`` bytes.
    """

    def __init__(
        self,
        path: str,
        reason: str,
        *,
        readable_bytes: int,
        readable_chunks: int,
        readable_messages: int,
    ) -> None:
        super().__init__(
            f"{path}: {reason}; readable: {readable_messages} messages in "
            f"{readable_chunks} complete chunks ({readable_bytes} bytes); "
            f"open it leniently to use them or run `wim-record repair` on the bag"
        )
        self.path = path
        self.reason = reason
        self.readable_bytes = readable_bytes
        self.readable_chunks = readable_chunks
        self.readable_messages = readable_messages


class BagWriteError(BagError, OSError):
    """Writing failed (disk full, I/O error): names the file and what was kept."""

    def __init__(self, path: str, reason: str, *, kept_messages: int, kept_bytes: int) -> None:
        super().__init__(
            f"{path}: {reason}; recording stopped, kept {kept_messages} messages "
            f"({kept_bytes} bytes) in complete chunks"
        )
        self.path = path
        self.reason = reason
        self.kept_messages = kept_messages
        self.kept_bytes = kept_bytes
