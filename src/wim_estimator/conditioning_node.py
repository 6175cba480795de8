"""`wim-conditioning-node`: raw blocks in, conditioned blocks out (``python -m ...``).

A thin shell over `wim_estimator.conditioning.Conditioner`: calibration gains and
offsets, the configured low-pass/notch filter (state carried across blocks), tare
tracking while the axle counter says the section is clear (or, with
``tare.section_from: levels``, while the block's own levels say so, as the offline
``wim-estimate`` does), channel health. It
declares the filter it applies on ``wim/conditioning`` (transient-local) so the
estimator's basis applies the same one, and reports the health of every channel
and of itself on ``/diagnostics``.

The site (channels, rate) comes from ``wim/site`` (transient-local); blocks that
arrive before it are held (bounded) and processed when it comes. A block that does
not fit the site (channels, rate, layout) is rejected, counted by reason and
reported; the node goes on.
"""

from __future__ import annotations

import sys
import time
from collections import deque
from collections.abc import Sequence

from rclpy.parameter import Parameter

from wim_estimator.conditioning import (
    Conditioner,
    ConditioningConfig,
    FilterSpec,
    SectionOccupancy,
    calibration_from_mapping,
)
from wim_estimator.health import HealthLimits
from wim_msgs_py import convert, topics
from wim_msgs_py.errors import RecordError
from wim_msgs_py.nodes import (
    GuardedNode,
    Param,
    declare_params,
    max_block_samples,
    refuse_site_change,
    run_node,
)
from wim_msgs_py.records import SiteInfo

PENDING_BLOCKS = 200

PARAMS = (
    Param("filter.lowpass_hz", 0.0, "Butterworth low-pass cut-off (Hz); 0: none"),
    Param("filter.lowpass_order", 4, "order of the low-pass (1..12)"),
    Param("filter.notch_hz", Parameter.Type.DOUBLE_ARRAY, "notch centre frequencies (Hz)"),
    Param("filter.notch_q", 30.0, "quality factor of every notch"),
    Param("tare.enabled", True, "track and subtract the zero while the section is clear"),
    Param("tare.tau_s", 30.0, "time constant of the tare average (s of clear section)"),
    Param("tare.section_from", "counter", "who says the section is clear: 'counter' (the "
          "axle counter) or 'levels' (the block's own levels, as wim-estimate does)",
          choices=("counter", "levels")),
    Param("tare.margin_s", 0.5, "section taken as occupied this long after the counter's "
          "last detection of a train (s)"),
    Param("calibration.gains", Parameter.Type.DOUBLE_ARRAY,
          "conditioned = gain * (raw - offset), one gain per channel in site order"),
    Param("calibration.offsets", Parameter.Type.DOUBLE_ARRAY,
          "one offset per channel in site order (channel unit)"),
    Param("health.stuck_samples", 200, "identical samples in a row that flag a stuck channel"),
    Param("health.saturation_fraction", 1.0, "|sample| >= this fraction of range: saturated"),
    Param("health.hold_s", 2.0, "how long a condition stays reported after it clears (s)"),
    Param("mask_bad_channels", False, "output NaN for channels whose health is error"),
    Param("wait_for_subscribers", 1, "hold conditioned blocks until this many subscribers "
          "are matched (the estimator: nothing lost at start)"),
    Param("wait_for_subscribers_timeout_s", 30.0, "then publish anyway (s)"),
    Param("diagnostics_period_s", 1.0, "period of the /diagnostics status (s)"),
)


def filter_spec(values: dict) -> FilterSpec:
    """The filter of the node's parameter values (``RecordError`` if bad)."""
    return FilterSpec(
        lowpass_hz=values["filter.lowpass_hz"] or None,
        lowpass_order=values["filter.lowpass_order"],
        notch_hz=tuple(values["filter.notch_hz"] or ()),
        notch_q=values["filter.notch_q"],
    )


def conditioning_config(values: dict, site: SiteInfo) -> ConditioningConfig:
    """The core's configuration from the node's parameter values (``ConfigError`` if bad)."""
    spec = filter_spec(values)
    names = site.channel_names
    cal: dict[str, dict[str, float]] = {}
    for key in ("gains", "offsets"):
        given = list(values[f"calibration.{key}"] or ())
        if given and len(given) != len(names):
            raise RecordError(f"calibration.{key}",
                              f"has {len(given)} values for {len(names)} channels {list(names)}")
        for name, v in zip(names, given, strict=False):
            cal.setdefault(name, {})[key[:-1]] = float(v)
    limits = HealthLimits(
        stuck_samples=values["health.stuck_samples"],
        saturation_fraction=values["health.saturation_fraction"],
        hold_s=values["health.hold_s"],
    )
    return ConditioningConfig(
        filter=spec, tare=values["tare.enabled"], tare_tau_s=values["tare.tau_s"],
        calibration=calibration_from_mapping(cal, names), health=limits,
        mask_bad_channels=values["mask_bad_channels"],
    )


class ConditioningNode(GuardedNode):
    """Conditions the raw blocks of one site; see the module docstring."""

    def __init__(self) -> None:
        super().__init__("wim_conditioning")
        self.p = declare_params(self, PARAMS)
        filter_spec(self.p)  # bad parameters fail at start, naming the field
        if self.p["tare.section_from"] not in ("counter", "levels"):
            raise RecordError("tare.section_from", f"must be 'counter' or 'levels', got "
                              f"{self.p['tare.section_from']!r}")
        self.site: SiteInfo | None = None
        self.core: Conditioner | None = None
        self.occupancy: SectionOccupancy | None = None
        self._pending: deque = deque(maxlen=PENDING_BLOCKS)
        self._held: deque = deque()  # conditioned, waiting for the subscribers
        self._released = False
        self._started = time.monotonic()
        self.out = self.create_publisher(topics.CONDITIONED_BLOCKS.msg_class(),
                                         topics.CONDITIONED_BLOCKS.name,
                                         topics.CONDITIONED_BLOCKS.qos_profile())
        self.filter_pub = self.create_publisher(topics.CONDITIONING.msg_class(),
                                                topics.CONDITIONING.name,
                                                topics.CONDITIONING.qos_profile())
        self.diag = self.create_publisher(topics.DIAGNOSTICS.msg_class(), topics.DIAGNOSTICS.name,
                                          topics.DIAGNOSTICS.qos_profile())
        # Detections first: when a detection and a block are both ready, the executor
        # takes the detection first (subscriptions are served in creation order).
        self.create_subscription(topics.AXLE_COUNTER.msg_class(), topics.AXLE_COUNTER.name,
                                 self._on_detection, topics.AXLE_COUNTER.qos_profile())
        self.create_subscription(topics.SITE.msg_class(), topics.SITE.name, self._on_site,
                                 topics.SITE.qos_profile())
        self.create_subscription(topics.RAW_BLOCKS.msg_class(), topics.RAW_BLOCKS.name,
                                 self._on_block, topics.RAW_BLOCKS.qos_profile())
        self.create_wall_timer(self.p["diagnostics_period_s"], self._publish_diagnostics)
        self.create_wall_timer(0.05, self._publish_held)

    def _on_site(self, msg: object) -> None:
        try:
            site = convert.site_from_msg(msg)
            if site == self.site:
                return
            refuse_site_change(self.site, site)
            core = Conditioner(site, conditioning_config(self.p, site),
                               name_prefix=f"wim/{site.site_id}/conditioning")
        except RecordError as exc:  # ConfigError is a RecordError too
            self.health.reject("site", str(exc))
            return
        self.site, self.core = site, core
        self.occupancy = SectionOccupancy(site, margin_s=self.p["tare.margin_s"])
        self.filter_pub.publish(convert.filter_to_msg(core.filter_spec))
        self.get_logger().info(f"site {site.site_id}: {len(site.channels)} channels at "
                               f"{site.sample_rate_hz:g} Hz, filter {core.filter_spec}")
        while self._pending:
            self._condition(self._pending.popleft())

    def _on_detection(self, msg: object) -> None:
        if self.occupancy is None:
            return  # no train can be on the section before the site is known
        try:
            self.occupancy.add(convert.detection_from_msg(
                msg, heads=self.site.counter_heads_x_m.keys()))
        except RecordError as exc:
            self.health.reject("detection", str(exc))

    def _on_block(self, msg: object) -> None:
        self.health.count("blocks_in")
        if self.core is None:
            if len(self._pending) == self._pending.maxlen:
                self.health.reject("no_site", "block dropped: no site description yet")
            self._pending.append(msg)
            return
        self._condition(msg)

    def _condition(self, msg: object) -> None:
        assert self.core is not None and self.occupancy is not None and self.site is not None
        try:
            block = convert.block_from_msg(
                msg, channels=self.site.channel_names, rate_hz=self.site.sample_rate_hz,
                max_samples=max_block_samples(self.site.sample_rate_hz))
            clear = (self.occupancy.clear(block.stamp_ns, block.end_ns)
                     if self.p["tare.section_from"] == "counter" else None)
            out = self.core.process(block, section_clear=clear)
        except RecordError as exc:
            self.health.reject("block", str(exc))
            return
        self._held.append(convert.block_to_msg(out))
        self._publish_held()

    def _publish_held(self) -> None:
        """Publish the conditioned blocks, once the expected subscribers are matched."""
        if not self._held:
            return
        if not self._released:
            waited = time.monotonic() - self._started > self.p["wait_for_subscribers_timeout_s"]
            if self.out.get_subscription_count() < self.p["wait_for_subscribers"] and not waited:
                return
            self._released = True
        while self._held:
            self.out.publish(self._held.popleft())
            self.health.count("blocks_out")

    def _publish_diagnostics(self) -> None:
        statuses = list(self.core.health()) if self.core is not None else []
        level = "ok" if self.core is not None else "warn"
        message = "conditioning" if self.core is not None else "waiting for the site"
        if self.health.counters["rejected"]:
            level, message = "warn", f"{self.health.counters['rejected']} message(s) rejected"
        own = self.health.status(f"wim/{self.site.site_id if self.site else '?'}/"
                                 f"conditioning/node", self.get_fully_qualified_name(),
                                 level, message)
        self.diag.publish(convert.health_to_msg([own, *statuses],
                                                self.get_clock().now().nanoseconds))


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``wim-conditioning-node``; ROS arguments after ``--ros-args``."""
    return run_node(ConditioningNode, argv, PARAMS, __doc__.split("\n\n")[0])


if __name__ == "__main__":
    sys.exit(main())
