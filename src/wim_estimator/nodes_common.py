"""What every WIM node shares: parameters with descriptors, health counters, the
``/diagnostics`` status, and a ``main`` that shuts down cleanly on SIGINT/SIGTERM.

Node policy (all three nodes): a bad message never kills a node. It is logged
(throttled), counted by reason, reported on ``/diagnostics``, and the node goes on.
"""

from __future__ import annotations

import sys
from collections import Counter, deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from std_msgs.msg import String

from wim_msgs_py import jsoncodec
from wim_msgs_py.errors import WimError
from wim_msgs_py.qos import reliable
from wim_msgs_py.records import AxleDetection, FilterSpec, HealthStatus, SiteInfo
from wim_msgs_py.topics import Topic

LOG_THROTTLE_S = 5.0

# The filter the conditioning applies, declared for the estimator's basis. Not yet in
# wim_msgs_py.topics / jsoncodec: defined here with the contract's conventions (a JSON
# document with a schema id on a transient-local String topic) until it moves there.
FILTER_SCHEMA = "wim/filter_spec/1"
jsoncodec.SCHEMAS.setdefault(FilterSpec, FILTER_SCHEMA)
CONDITIONING_TOPIC = Topic(
    "wim/conditioning", "std_msgs/msg/String", reliable(1, transient_local=True), "FilterSpec",
    f"JSON {FILTER_SCHEMA}: Hz",
)


def filter_to_msg(spec: FilterSpec) -> String:
    return String(data=jsoncodec.to_json(spec))


def filter_from_msg(msg: String) -> FilterSpec:
    return jsoncodec.from_json(FilterSpec, msg.data)


@dataclass(frozen=True)
class Param:
    """One ROS parameter of a node: name, default (fixes the type) and what it means.

    ``default`` may be a ``Parameter.Type`` (e.g. ``DOUBLE_ARRAY``): a typed
    parameter without a value, None unless set (ROS has no typed empty array).
    """

    name: str
    default: Any
    description: str
    read_only: bool = True


def declare_params(node: Node, params: Sequence[Param]) -> dict[str, Any]:
    """Declare ``params`` on ``node`` with descriptors; their values (overrides applied).

    Read-only by default: the nodes read their parameters once at start-up.
    """
    return {
        p.name: node.declare_parameter(
            p.name, p.default, ParameterDescriptor(description=p.description,
                                                   read_only=p.read_only)).value
        for p in params
    }


class Health:
    """Counters of a node (messages in/out, rejections by reason) for ``/diagnostics``.

    ``count(key)`` bumps a counter; ``reject(reason, detail)`` counts one rejected
    message under ``rejected.<reason>`` and logs it, throttled per reason.
    """

    def __init__(self, node: Node) -> None:
        self._node = node
        self.counters: Counter[str] = Counter()
        self.values: dict[str, str] = {}
        self.last_problem = ""

    def count(self, key: str, n: int = 1) -> None:
        self.counters[key] += n

    def reject(self, reason: str, detail: str) -> None:
        self.counters[f"rejected.{reason}"] += 1
        self.counters["rejected"] += 1
        self.last_problem = f"{reason}: {detail}"
        self._node.get_logger().warning(
            f"rejected message ({reason}): {detail}", throttle_duration_sec=LOG_THROTTLE_S
        )

    def status(self, name: str, hardware_id: str, level: str, message: str) -> HealthStatus:
        """The node's own status: every counter, every value, the last rejection."""
        values = [(k, str(v)) for k, v in sorted(self.counters.items())]
        values += sorted(self.values.items())
        if self.last_problem:
            values.append(("last_rejection", self.last_problem))
        return HealthStatus(name=name, level=level, message=message, hardware_id=hardware_id,
                            values=tuple(values))


class SectionOccupancy:
    """Whether an axle may be on the section, from the axle counter (for the tare).

    The section counts as occupied from the block holding a train's first entry
    detection to ``margin_s`` after the exit head has counted as many axles as the
    entry head (with a single head: to ``margin_s`` after each detection). The entry
    head lies before the zone where an axle loads a channel, so no margin is needed
    before the first detection (and none could be had causally).

    Causal in stream time: for a block ending at ``end_ns`` only detections stamped
    before ``end_ns`` count, so the answer does not depend on whether a later
    detection happened to arrive before the block (online and offline agree).
    """

    def __init__(self, site: SiteInfo, *, margin_s: float) -> None:
        heads = sorted(site.counter_heads_x_m, key=site.counter_heads_x_m.__getitem__)
        self.entry, self.exit = heads[0], heads[-1]
        self.margin_ns = round(margin_s * 1e9)
        # [first detection ns, closing detection ns or None]
        self._spans: deque[list[int | None]] = deque(maxlen=64)
        self._n_in = self._n_out = 0

    def add(self, det: AxleDetection) -> None:
        if self.entry == self.exit:
            self._spans.append([det.stamp_ns, det.stamp_ns])
            return
        open_span = self._spans[-1] if self._spans and self._spans[-1][1] is None else None
        if det.head == self.entry:
            if open_span is None:
                self._spans.append([det.stamp_ns, None])
                self._n_in = self._n_out = 0
            self._n_in = max(self._n_in, det.axle_index + 1)
        elif det.head == self.exit and open_span is not None:
            self._n_out = max(self._n_out, det.axle_index + 1)
            if self._n_out >= self._n_in:
                open_span[1] = det.stamp_ns

    def clear(self, start_ns: int, end_ns: int) -> bool:
        """True when no axle can be on the section during [start_ns, end_ns)."""
        # A train detected by the end of the block (first < end_ns) and not known to
        # be gone margin_s before its start occupies it.
        return not any(
            first < end_ns and (last is None or last >= end_ns or last + self.margin_ns > start_ns)
            for first, last in self._spans)


def run_node(make_node: Callable[[], Node], argv: Sequence[str] | None = None) -> int:
    """``rclpy.init``, build the node, spin; exit 0 on Ctrl-C/SIGTERM, without traceback,
    2 with the reason for a bad parameter (``WimError`` while building the node).

    ``argv`` holds the ROS arguments (``--ros-args ...``); None means ``sys.argv``.
    A node that finishes by itself (e.g. the simulator at the end of its scenario)
    calls ``rclpy.try_shutdown()``, which ends the spin.
    """
    rclpy.init(args=list(sys.argv if argv is None else argv))
    node = None
    try:
        node = make_node()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except WimError as exc:  # a bad parameter: say which, exit 2
        print(f"{sys.argv[0].rsplit('/', 1)[-1]}: {exc}", file=sys.stderr)
        return 2
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
