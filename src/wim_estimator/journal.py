"""The estimator's journal: the passages it holds, on disk, so that a restarted
estimator says what the one that died had not reported.

One small JSON file, rewritten atomically (write, fsync, rename) whenever a passage
opens, closes or is reported, and at most every ``REFRESH_S`` while one is open (its
latest time):
``{"site_id": ..., "passages": [[passage_id, start_ns, last_ns, open], ...]}``
(``last_ns``: the latest time known of the train; ``open``: its passage had not
closed). A damaged or foreign file reads as empty: the journal can only add
not-weighed reports, never lose a weighed one.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

Entry = tuple[str, int, int, bool]
REFRESH_S = 1.0


class Journal:
    """The journal file at ``path``; ``in_flight`` holds the passages being solved."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.in_flight: dict[str, Entry] = {}
        self._written: list[Entry] | None = None
        self._written_at = 0.0

    def read(self, site_id: str) -> list[Entry]:
        """What the journal lists for ``site_id`` (empty if missing, damaged or another
        site's); the file is then emptied, as those passages are now reported."""
        try:
            doc = json.loads(self.path.read_text())
            entries = [(str(p), int(s), int(e), bool(o)) for p, s, e, o in doc["passages"]]
            ok = doc["site_id"] == site_id
        except (OSError, ValueError, KeyError, TypeError):
            return []
        self.write(site_id, [])
        return entries if ok else []

    def write(self, site_id: str, pending: list[Entry]) -> None:
        """Record ``pending`` and what is in flight, if that changed (atomically)."""
        entries = sorted({*pending, *self.in_flight.values()})
        # a passage that opened, closed or went is written at once; only a moving last_ns
        # waits (closed in the file as open, a kill would give its report a stale end)
        same = self._written is not None and [(e[0], e[3]) for e in entries] == [
            (e[0], e[3]) for e in self._written]
        if entries == self._written or (
                same and time.monotonic() - self._written_at < REFRESH_S):
            return
        tmp = self.path.with_name(f".{self.path.name}.tmp")
        with open(tmp, "w") as f:
            json.dump({"site_id": site_id, "passages": entries}, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.path)
        self._written, self._written_at = entries, time.monotonic()
