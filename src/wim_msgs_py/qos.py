"""QoS profiles of the contract as plain data, convertible to rclpy on demand.

A ``QosSpec`` is what ``docs/interfaces.md`` tables and what a rosbag2 writer
puts into ``offered_qos_profiles``; ``to_rclpy()`` builds the ``QoSProfile``
a node passes to ``create_publisher``/``create_subscription``. rclpy is only
imported there, so the bag tools and the cores never load the ROS libraries.
Policy words are the rmw spellings (``rmw_qos_*_policy_to_str``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from wim_msgs_py.errors import RecordError

RELIABILITIES = ("reliable", "best_effort")
DURABILITIES = ("volatile", "transient_local")
HISTORIES = ("keep_last", "keep_all")


@dataclass(frozen=True)
class QosSpec:
    """Reliability, durability, history and depth of one endpoint.

    Deadline and lifespan are infinite, liveliness automatic (the rmw
    defaults, spelled out so that compatibility checks are definite).
    """

    reliability: str
    durability: str
    history: str
    depth: int

    def __post_init__(self) -> None:
        for name, value, allowed in (
            ("reliability", self.reliability, RELIABILITIES),
            ("durability", self.durability, DURABILITIES),
            ("history", self.history, HISTORIES),
        ):
            if value not in allowed:
                raise RecordError(f"qos.{name}", f"must be one of {allowed}, got {value!r}")
        if self.history == "keep_last" and self.depth < 1:
            raise RecordError("qos.depth", f"must be >= 1 with keep_last, got {self.depth}")

    def as_dict(self) -> dict[str, Any]:
        """``{"reliability", "durability", "history", "depth"}`` with rmw policy words."""
        return {
            "reliability": self.reliability,
            "durability": self.durability,
            "history": self.history,
            "depth": self.depth,
        }

    def to_rclpy(self) -> Any:
        """The equivalent ``rclpy.qos.QoSProfile``."""
        # Imported here: rclpy.qos loads the ROS C libraries.
        from rclpy.qos import (
            DurabilityPolicy,
            HistoryPolicy,
            LivelinessPolicy,
            QoSProfile,
            ReliabilityPolicy,
        )

        return QoSProfile(
            reliability=ReliabilityPolicy[self.reliability.upper()],
            durability=DurabilityPolicy[self.durability.upper()],
            history=HistoryPolicy[self.history.upper()],
            depth=self.depth,
            liveliness=LivelinessPolicy.AUTOMATIC,
        )


def reliable(depth: int, *, transient_local: bool = False) -> QosSpec:
    """Reliable keep-last of ``depth`` samples, volatile unless ``transient_local``."""
    durability = "transient_local" if transient_local else "volatile"
    return QosSpec("reliable", durability, "keep_last", depth)


# REP-2003 sensor-data profile (rmw_qos_profile_sensor_data): best effort, depth 5.
SENSOR_DATA = QosSpec("best_effort", "volatile", "keep_last", 5)
# rclcpp::ClockQoS, what rosbag2's player and the rclpy time source use for /clock.
CLOCK = QosSpec("best_effort", "volatile", "keep_last", 1)
