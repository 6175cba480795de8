"""From one site to a network: the site store (SQLite), delivery to a central over
zenoh (TLS, mutual authentication, per-site access control), the central store
(PostgreSQL), the queries both share, the ``wim-fleet`` tool and the dashboard.

The cores import no rclpy; the ROS shell is ``wim_fleet.store_node``.
"""

from wim_fleet.health_sampling import HealthSampler
from wim_fleet.rows import (
    Entry,
    alarm_entry,
    health_entry,
    passage_entry,
    project,
    vehicle_entry,
)
from wim_fleet.schema import Dialect, for_dialect
from wim_fleet.sitestore import Retention, SiteStore, migrate_sqlite, open_sqlite

__all__ = [
    "Dialect",
    "Entry",
    "HealthSampler",
    "Retention",
    "SiteStore",
    "alarm_entry",
    "for_dialect",
    "health_entry",
    "migrate_sqlite",
    "open_sqlite",
    "passage_entry",
    "project",
    "vehicle_entry",
]
