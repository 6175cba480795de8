"""Channel health of a stream of raw sample blocks, summarised for ``/diagnostics``.

Conditions, per channel (levels: ``error`` makes the channel unusable, ``warn``
degrades it):

- ``nonfinite``: NaN/inf samples (``warn``; ``error`` when a whole block is);
- ``stuck``: the same value for at least ``stuck_samples`` consecutive samples
  while a neighbour's value changes (``error``); an idle noise-free channel is
  therefore not stuck while the whole section is idle;
- ``saturated``: ``|x| >= saturation_fraction * range`` (``warn``);
- ``dead``: peak-to-peak within a block below ``dead_fraction * range`` while
  a neighbour carries load (peak-to-peak above ``active_fraction * range``)
  (``error``); kept until the channel moves again.

Stream conditions: missing samples between blocks (a block whose stamp is
later than the previous block's end), overlapping or out-of-order blocks,
rejected blocks (``warn``). Transient conditions (non-finite, saturated,
stream) stay reported for ``hold_s`` of stream time after they were last seen,
so a 1 Hz diagnostics publisher does not miss them; every condition clears by
itself once the data are healthy again.

Neighbours of a channel: channels of the same rail within ``neighbour_m``
(all other channels if there are none).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from wim_estimator.errors import ConfigError
from wim_msgs_py.records import HealthStatus, SiteInfo

__all__ = ["ChannelHealthMonitor", "HealthLimits"]


@dataclass(frozen=True)
class HealthLimits:
    """Thresholds of the health checks (fractions are of each channel's range)."""

    stuck_samples: int = 200
    saturation_fraction: float = 1.0
    dead_fraction: float = 1e-3
    active_fraction: float = 0.2
    neighbour_m: float = 1.3
    hold_s: float = 2.0

    def __post_init__(self) -> None:
        if int(self.stuck_samples) != self.stuck_samples or self.stuck_samples < 2:
            raise ConfigError("health.stuck_samples", f"must be an integer >= 2, got "
                              f"{self.stuck_samples}")
        for name in ("saturation_fraction", "dead_fraction", "active_fraction",
                     "neighbour_m", "hold_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"health.{name}", f"must be finite and >= 0, got {value}")


class ChannelHealthMonitor:
    """Health state of every channel of a site, updated block by block.

    Parameters
    ----------
    site : channel names, rails, positions and ranges.
    limits : thresholds.
    name_prefix : the stream status is named ``name_prefix``, channel statuses
        ``name_prefix/<channel>``.
    """

    def __init__(self, site: SiteInfo, limits: HealthLimits, *, name_prefix: str) -> None:
        self.limits = limits
        self.names = site.channel_names
        self.prefix = name_prefix
        n = len(self.names)
        self._range = np.array([c.range for c in site.channels])
        x = np.array([c.x_m for c in site.channels])
        rail = np.array([c.rail for c in site.channels])
        near = (np.abs(x[:, None] - x[None, :]) <= limits.neighbour_m) & (
            rail[:, None] == rail[None, :])
        np.fill_diagonal(near, False)
        alone = ~near.any(axis=1)
        near[alone] = ~np.eye(n, dtype=bool)[alone]
        self._near = near
        never = -(2**62)
        self._last_value = np.full(n, np.nan)
        self._run = np.zeros(n, dtype=np.int64)
        self._stuck = np.zeros(n, dtype=bool)
        self._dead = np.zeros(n, dtype=bool)
        self._all_nonfinite = np.zeros(n, dtype=bool)
        self._nonfinite_total = np.zeros(n, dtype=np.int64)
        self._saturated_total = np.zeros(n, dtype=np.int64)
        self._nonfinite_ns = np.full(n, never, dtype=np.int64)
        self._saturated_ns = np.full(n, never, dtype=np.int64)
        self._never = never
        self.blocks = 0
        self.gaps = 0
        self.missing_samples = 0
        self.overlaps = 0
        self.rejected = 0
        self.last_rejection = ""
        self._stream_ns = never
        self._prev_end_ns: int | None = None
        self._latest_ns: int | None = None

    # ---------------------------------------------------------------- updates
    def reject(self, reason: str) -> None:
        """Count a rejected block."""
        self.rejected += 1
        self.last_rejection = reason
        if self._latest_ns is not None:
            self._stream_ns = self._latest_ns

    def update(self, stamp_ns: int, rate_hz: float, raw: np.ndarray) -> None:
        """Check one block: first-sample stamp (ns), rate (Hz) and raw samples,
        array (n_channels, n_samples) in site order."""
        n = raw.shape[1]
        end_ns = stamp_ns + round(n * 1e9 / rate_hz)
        if self._prev_end_ns is not None:
            gap = round((stamp_ns - self._prev_end_ns) * rate_hz * 1e-9)
            if gap > 0:
                self.gaps += 1
                self.missing_samples += gap
                self._stream_ns = end_ns
            elif gap < 0:
                self.overlaps += 1
                self._stream_ns = end_ns
        self._prev_end_ns = end_ns if self._prev_end_ns is None else max(self._prev_end_ns,
                                                                         end_ns)
        self._latest_ns = self._prev_end_ns
        self.blocks += 1

        finite = np.isfinite(raw)
        n_bad = n - finite.sum(axis=1)
        self._all_nonfinite = n_bad == n
        self._nonfinite_total += n_bad
        self._nonfinite_ns[n_bad > 0] = end_ns
        saturated = (np.abs(np.where(finite, raw, 0.0))
                     >= self.limits.saturation_fraction * self._range[:, None]).sum(axis=1)
        self._saturated_total += saturated
        self._saturated_ns[saturated > 0] = end_ns

        hi = np.max(np.where(finite, raw, -np.inf), axis=1)
        lo = np.min(np.where(finite, raw, np.inf), axis=1)
        ptp = np.where(finite.any(axis=1), hi - lo, 0.0)
        varied = ptp > self.limits.dead_fraction * self._range
        active = ptp >= self.limits.active_fraction * self._range
        neighbour_varied = (self._near & varied[None, :]).any(axis=1)
        neighbour_active = (self._near & active[None, :]).any(axis=1)

        self._update_runs(raw)
        stuck_now = self._run >= self.limits.stuck_samples
        self._stuck = np.where(neighbour_varied, stuck_now, self._stuck & stuck_now)
        quiet = ~varied & finite.any(axis=1)
        self._dead = np.where(neighbour_active, quiet, self._dead & quiet)

    def _update_runs(self, raw: np.ndarray) -> None:
        """Length of the run of equal values at the end of each channel's stream."""
        n = raw.shape[1]
        same = np.empty(raw.shape, dtype=bool)
        same[:, 0] = raw[:, 0] == self._last_value
        same[:, 1:] = raw[:, 1:] == raw[:, :-1]
        breaks = ~same
        any_break = breaks.any(axis=1)
        last_break = n - 1 - np.argmax(breaks[:, ::-1], axis=1)
        tail = n - 1 - last_break  # equal samples after the last break
        self._run = np.where(any_break, tail + 1, self._run + n)
        self._last_value = raw[:, -1].copy()

    # ---------------------------------------------------------------- reports
    def in_error(self) -> np.ndarray:
        """Bool array (n_channels,): channels whose level is ``error``."""
        return self._stuck | self._dead | self._all_nonfinite

    def conditions(self) -> list[list[str]]:
        """Active conditions of every channel (``nonfinite``, ``stuck``, ...)."""
        now = self._latest_ns if self._latest_ns is not None else self._never
        hold = round(self.limits.hold_s * 1e9)
        out = []
        for j in range(len(self.names)):
            active = []
            if self._all_nonfinite[j] or now - self._nonfinite_ns[j] < hold:
                active.append("nonfinite")
            if self._stuck[j]:
                active.append("stuck")
            if now - self._saturated_ns[j] < hold:
                active.append("saturated")
            if self._dead[j]:
                active.append("dead")
            out.append(active)
        return out

    def statuses(self) -> tuple[HealthStatus, ...]:
        """One `HealthStatus` per channel, then the stream's; ``stale`` before any block."""
        errors = self.in_error()
        out = []
        for j, (name, active) in enumerate(zip(self.names, self.conditions(), strict=True)):
            if self._latest_ns is None:
                level = "stale"
            elif errors[j]:
                level = "error"
            else:
                level = "warn" if active else "ok"
            out.append(HealthStatus(
                name=f"{self.prefix}/{name}",
                level=level,
                message=", ".join(active) if active else ("no data" if level == "stale"
                                                          else "ok"),
                hardware_id=name,
                values=(
                    ("nonfinite_samples", str(int(self._nonfinite_total[j]))),
                    ("saturated_samples", str(int(self._saturated_total[j]))),
                    ("equal_run_samples", str(int(self._run[j]))),
                    ("stuck", str(bool(self._stuck[j])).lower()),
                    ("dead", str(bool(self._dead[j])).lower()),
                ),
            ))
        now = self._latest_ns
        recent = now is not None and now - self._stream_ns < round(self.limits.hold_s * 1e9)
        if now is None:
            level, message = "stale", "no data"
        elif recent:
            level, message = "warn", "missing, overlapping or rejected blocks"
        else:
            level, message = "ok", "ok"
        out.append(HealthStatus(
            name=self.prefix,
            level=level,
            message=message,
            values=(
                ("blocks", str(self.blocks)),
                ("gaps", str(self.gaps)),
                ("missing_samples", str(self.missing_samples)),
                ("overlapping_blocks", str(self.overlaps)),
                ("rejected_blocks", str(self.rejected)),
                ("last_rejection", self.last_rejection),
                ("channels_in_error", str(int(errors.sum()))),
            ),
        ))
        return tuple(out)
