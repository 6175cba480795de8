"""Which health statuses a store keeps: ``/diagnostics`` repeats every status
about once a second, so a store keeps a status when its level or message
changed, or when ``period_s`` has passed since the last one it kept under the
same name (a site's health over a year then costs a few rows per channel and
hour, and no change is missed)."""

from __future__ import annotations

from wim_msgs_py.records import HealthStatus


class HealthSampler:
    """Decides, per status name, whether a status is worth keeping."""

    def __init__(self, period_s: float = 300.0) -> None:
        self.period_ns = round(period_s * 1e9)
        self._last: dict[str, tuple[int, str, str]] = {}

    def keep(self, status: HealthStatus, stamp_ns: int) -> bool:
        last = self._last.get(status.name)
        if (last is not None and (last[1], last[2]) == (status.level, status.message)
                and 0 <= stamp_ns - last[0] < self.period_ns):
            return False
        self._last[status.name] = (stamp_ns, status.level, status.message)
        return True
