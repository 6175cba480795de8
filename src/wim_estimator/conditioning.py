"""Signal conditioning core: calibration, filtering, tare tracking, channel health.

`Conditioner.process` turns a raw `SampleBlock` into a conditioned one, in this
order, per channel:

1. health checks on the raw samples (`wim_estimator.health`);
2. calibration ``y = gain * (raw - offset)`` (site calibration gains/offsets);
3. the causal filter of a `FilterSpec` (notches, then a Butterworth low-pass)
   as second-order sections whose state is carried from block to block, so
   the output does not depend on how the stream is cut into blocks;
4. tare: subtraction of a slowly tracked zero, updated only while the section
   is clear (no axle near), as an exponential average with time constant
   ``tare_tau_s`` (a running mean until that much clear time has been seen).

Non-finite raw samples, and samples far beyond their channel's declared range
(``over_range``), come out NaN; the filter is fed the last good value instead,
so one NaN or one wild value does not poison its state. `apply_filter_spec` is the same
filter from rest on a whole array: the estimator applies it to its basis.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from scipy import signal

from wim_estimator.errors import ConfigError
from wim_estimator.health import ChannelHealthMonitor, HealthLimits
from wim_msgs_py.errors import RecordError
from wim_msgs_py.records import AxleDetection, FilterSpec, HealthStatus, SampleBlock, SiteInfo

__all__ = [
    "ChannelCalibration",
    "Conditioner",
    "ConditioningConfig",
    "FilterSpec",
    "SectionOccupancy",
    "StreamFilter",
    "TareTracker",
    "apply_filter_spec",
    "calibration_from_mapping",
    "design_sos",
]


def design_sos(spec: FilterSpec, rate_hz: float) -> np.ndarray:
    """Second-order sections of ``spec`` at ``rate_hz``, array (n_sections, 6).

    Zero sections for an identity spec.

    Raises
    ------
    ConfigError
        (``filter.lowpass_hz`` / ``filter.notch_hz``) for a frequency at or
        above the Nyquist frequency.
    """
    nyquist = 0.5 * rate_hz
    sections = []
    for f0 in spec.notch_hz:
        if f0 >= nyquist:
            raise ConfigError("filter.notch_hz", f"{f0} Hz is not below Nyquist {nyquist} Hz")
        b, a = signal.iirnotch(f0, spec.notch_q, fs=rate_hz)
        sections.append(signal.tf2sos(b, a))
    if spec.lowpass_hz is not None:
        if spec.lowpass_hz >= nyquist:
            raise ConfigError(
                "filter.lowpass_hz", f"{spec.lowpass_hz} Hz is not below Nyquist {nyquist} Hz"
            )
        sections.append(
            signal.butter(spec.lowpass_order, spec.lowpass_hz, btype="low", fs=rate_hz,
                          output="sos")
        )
    return np.concatenate(sections, axis=0) if sections else np.zeros((0, 6))


def apply_filter_spec(x: np.ndarray, spec: FilterSpec | None, rate_hz: float) -> np.ndarray:
    """Filter ``x`` along its last axis with ``spec``, causally, from rest.

    Parameters
    ----------
    x : array (..., n_samples), sampled at ``rate_hz``.
    spec : the filter; None or an identity spec returns a copy of ``x``.
    rate_hz : sample rate (Hz).

    Returns
    -------
    array of the shape of ``x``, float64.
    """
    data = np.array(x, dtype=np.float64)
    if spec is None or spec.is_identity:
        return data
    return signal.sosfilt(design_sos(spec, rate_hz), data, axis=-1)


class StreamFilter:
    """The filter of a `FilterSpec` over a stream of blocks (n_channels, n), state carried.

    The state starts at rest, or (``steady=True``, the default) in the steady
    state of the first sample, so a raw offset does not ring at start-up.
    """

    def __init__(self, spec: FilterSpec, rate_hz: float, n_channels: int, *,
                 steady: bool = True) -> None:
        self.spec = spec
        self.sos = design_sos(spec, rate_hz)
        self.n_channels = int(n_channels)
        self.steady = steady
        self._zi: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the state: the next block starts the filter afresh."""
        self._zi = None

    def process(self, x: np.ndarray) -> np.ndarray:
        """Filter one block, array (n_channels, n_samples) -> same shape (finite input)."""
        data = np.asarray(x, dtype=np.float64)
        if self.sos.shape[0] == 0:
            return data.copy()
        if self._zi is None:
            zi = signal.sosfilt_zi(self.sos)  # (n_sections, 2), unit step steady state
            first = data[:, 0] if self.steady else np.zeros(self.n_channels)
            self._zi = zi[:, None, :] * first[None, :, None]
        y, self._zi = signal.sosfilt(self.sos, data, axis=-1, zi=self._zi)
        return y


class TareTracker:
    """Per-channel zero, tracked while the section is clear.

    While clear, the tare follows an exponential average with time constant
    ``tau_s``; until ``tau_s`` of clear samples have been seen it is their
    running mean, so the first estimate is good at once instead of starting
    from 0. While occupied it is frozen.
    """

    def __init__(self, n_channels: int, rate_hz: float, tau_s: float) -> None:
        if not (math.isfinite(tau_s) and tau_s > 0):
            raise ConfigError("conditioning.tare_tau_s", f"must be > 0, got {tau_s}")
        self.alpha = 1.0 - math.exp(-1.0 / (rate_hz * tau_s))
        self.n_warm = max(1, round(rate_hz * tau_s))
        self.value = np.zeros(n_channels)
        self.n_seen = 0

    def update(self, x: np.ndarray, clear: bool) -> np.ndarray:
        """Feed one block, array (n_channels, n) finite; returns the tare at each sample."""
        n = x.shape[1]
        if not clear:
            return np.repeat(self.value[:, None], n, axis=1)
        track = np.empty_like(x)
        n_warm = min(n, max(0, self.n_warm - self.n_seen))
        if n_warm:
            count = self.n_seen + np.arange(1, n_warm + 1)
            track[:, :n_warm] = (self.value[:, None] * self.n_seen
                                 + np.cumsum(x[:, :n_warm], axis=1)) / count
        if n > n_warm:
            a = self.alpha
            last = track[:, n_warm - 1] if n_warm else self.value
            track[:, n_warm:], _ = signal.lfilter(
                [a], [1.0, a - 1.0], x[:, n_warm:], axis=1, zi=(1.0 - a) * last[:, None]
            )
        self.value = track[:, -1].copy()
        self.n_seen += n
        return track


@dataclass(frozen=True)
class ChannelCalibration:
    """Site calibration of one channel: ``conditioned = gain * (raw - offset)``."""

    gain: float = 1.0
    offset: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.gain) and self.gain != 0):
            raise ConfigError("calibration.gain", f"must be finite and non-zero, got {self.gain}")
        if not math.isfinite(self.offset):
            raise ConfigError("calibration.offset", f"must be finite, got {self.offset}")


def calibration_from_mapping(values: Mapping[str, object], channels: tuple[str, ...]
                             ) -> dict[str, ChannelCalibration]:
    """Per-channel calibration from a mapping ``name -> gain`` or ``name -> {gain, offset}``.

    Raises
    ------
    ConfigError
        (``calibration.<name>``) for a channel the site does not have or a
        value that is neither a number nor a ``{gain, offset}`` mapping.
    """
    out = {}
    for name, value in values.items():
        path = f"calibration.{name}"
        if name not in channels:
            raise ConfigError(path, f"unknown channel, site has {list(channels)}")
        if isinstance(value, Mapping):
            unknown = set(value) - {"gain", "offset"}
            if unknown:
                raise ConfigError(path, f"unknown keys {sorted(unknown)}")
            gain, offset = value.get("gain", 1.0), value.get("offset", 0.0)
        else:
            gain, offset = value, 0.0
        try:
            out[name] = ChannelCalibration(float(gain), float(offset))  # type: ignore[arg-type]
        except (TypeError, ValueError) as exc:
            reason = (exc.reason if isinstance(exc, ConfigError)
                      else f"must be a number or {{gain, offset}}, got {value!r}")
            raise ConfigError(path, reason) from None
    return out


@dataclass(frozen=True)
class ConditioningConfig:
    """What the conditioning does.

    Attributes
    ----------
    filter : the filter applied (and declared to the estimator).
    steady_start : start the filter in the steady state of the first sample.
    tare : track and subtract the tare.
    tare_tau_s : time constant of the tare average (s of clear section).
    occupied_fraction : a block is taken as occupied (whatever the caller's
        word) when two channels' means depart from their tare by more than this
        fraction of their range.
    calibration : channel name -> `ChannelCalibration` (missing: gain 1, offset 0).
    health : thresholds of the channel-health checks.
    mask_bad_channels : output NaN for a channel whose health is ``error``
        (stuck, dead, all non-finite), so the estimator drops it.
    over_range : a raw sample beyond this many times its channel's declared
        range (``ChannelInfo.range``, about the raw zero) cannot be a load: it
        comes out NaN, as a non-finite one (the channel health reports it
        saturated), and is not weighed.
    """

    filter: FilterSpec = field(default_factory=FilterSpec)
    steady_start: bool = True
    tare: bool = True
    tare_tau_s: float = 30.0
    occupied_fraction: float = 0.05
    calibration: Mapping[str, ChannelCalibration] = field(default_factory=dict)
    health: HealthLimits = field(default_factory=HealthLimits)
    mask_bad_channels: bool = False
    over_range: float = 2.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.over_range) and self.over_range >= 1):
            raise ConfigError("conditioning.over_range", f"must be >= 1, got {self.over_range}")


class Conditioner:
    """Stateful conditioning of one site's stream of raw blocks (see the module doc).

    Parameters
    ----------
    site : channel names and order, sample rate, channel positions and ranges.
    config : default ``ConditioningConfig()``.
    name_prefix : prefix of the health status names, default
        ``wim/<site_id>/conditioning``.
    """

    def __init__(self, site: SiteInfo, config: ConditioningConfig | None = None, *,
                 name_prefix: str | None = None) -> None:
        self.site = site
        self.config = ConditioningConfig() if config is None else config
        self.rate_hz = float(site.sample_rate_hz)
        self.channels = site.channel_names
        unknown = set(self.config.calibration) - set(self.channels)
        if unknown:
            raise ConfigError("calibration", f"unknown channels {sorted(unknown)}")
        cals = [self.config.calibration.get(n, ChannelCalibration()) for n in self.channels]
        self.gain = np.array([c.gain for c in cals])
        self.offset = np.array([c.offset for c in cals])
        n_ch = len(self.channels)
        self._filter = StreamFilter(self.config.filter, self.rate_hz, n_ch,
                                    steady=self.config.steady_start)
        self._tare = TareTracker(n_ch, self.rate_hz, self.config.tare_tau_s)
        self._ranges = np.array([c.range for c in site.channels])
        self._max_raw = self.config.over_range * self._ranges
        self._last_finite: np.ndarray | None = None
        prefix = f"wim/{site.site_id}/conditioning" if name_prefix is None else name_prefix
        self.monitor = ChannelHealthMonitor(site, self.config.health, name_prefix=prefix)

    @property
    def filter_spec(self) -> FilterSpec:
        """The filter applied, to declare to the estimator."""
        return self.config.filter

    @property
    def tare(self) -> np.ndarray:
        """Current tare of each channel, array (n_channels,), conditioned unit."""
        return self._tare.value.copy()

    def health(self) -> tuple[HealthStatus, ...]:
        """One status per channel, then one for the stream (see `ChannelHealthMonitor`)."""
        return self.monitor.statuses()

    def process(self, block: SampleBlock, *, section_clear: bool | None = None) -> SampleBlock:
        """Condition one raw block.

        Parameters
        ----------
        block : raw samples; channels in any order (output: the site's order).
        section_clear : the caller's word (axle counter) on whether no axle is
            near during this block. The block's own levels have the last word
            (``occupied_fraction``): a block they show loaded is never tared,
            whatever the counter says (a head that missed the train, a
            detection stamped in the future, a counter stream late); None lets
            the levels alone decide. Where the levels decide, the output
            depends on the block boundaries.

        Raises
        ------
        RecordError
            (``block.rate_hz`` / ``block.channels``) for a block that does not
            fit the site; the stream state is unchanged and the block counted.
        """
        try:
            raw = block.data_for(self.channels, self.rate_hz)
        except RecordError as exc:
            self.monitor.reject(str(exc))
            raise
        self.monitor.update(block.stamp_ns, block.rate_hz, raw)
        with np.errstate(invalid="ignore"):
            finite = np.abs(raw - self.offset[:, None]) <= self._max_raw[:, None]  # NaN: False
        y = self.gain[:, None] * (raw - self.offset[:, None])
        y_fed = self._hold_last_finite(y, finite)
        y = self._filter.process(y_fed)
        if self.config.tare:
            # the levels have the last word: a train the counter missed (a head down, a
            # detection stamped in the future, a counter stream late) must not be tared
            clear = self._is_clear(y) and (section_clear is None or bool(section_clear))
            y = y - self._tare.update(y, clear)
        y[~finite] = np.nan
        if self.config.mask_bad_channels:
            y[self.monitor.in_error()] = np.nan
        return SampleBlock(stamp_ns=block.stamp_ns, rate_hz=block.rate_hz,
                           channels=self.channels, data=y)

    def _hold_last_finite(self, y: np.ndarray, finite: np.ndarray) -> np.ndarray:
        """``y`` with each non-finite sample replaced by the channel's last finite one."""
        if self._last_finite is None:
            first = np.array([row[f][0] if f.any() else 0.0 for row, f in zip(y, finite,
                                                                                 strict=True)])
            self._last_finite = first
        if finite.all():
            self._last_finite = y[:, -1].copy()
            return y
        n = y.shape[1]
        idx = np.maximum.accumulate(np.where(finite, np.arange(n)[None, :], -1), axis=1)
        rows = np.arange(y.shape[0])[:, None]
        held = np.where(idx >= 0, y[rows, np.maximum(idx, 0)], self._last_finite[:, None])
        self._last_finite = held[:, -1].copy()
        return held

    def _is_clear(self, y: np.ndarray) -> bool:
        """No axle in sight: fewer than two channels (one, on a one-channel site) depart
        from their tare by more than ``occupied_fraction`` of their range. A wheel loads
        neighbouring rail seats at once; one channel alone (a zero jump, a fault) must
        not freeze the tare of every channel for ever."""
        if self._tare.n_seen == 0:
            return True  # nothing to compare with yet: assume the usual idle start
        dev = np.abs(np.nanmean(y, axis=1) - self._tare.value)
        limit = self.config.occupied_fraction * self._ranges * np.abs(self.gain)
        return int(np.count_nonzero(dev > limit)) < min(2, dev.size)


class SectionOccupancy:
    """Whether an axle may be on the section, from the axle counter (the tare's caller word).

    The section counts as occupied from a train's first entry detection (entry
    head: smallest x, before the zone where an axle loads a channel, so no margin
    is needed before it) to ``margin_s`` after the exit head (largest x) has
    counted as many axles as the entry head; with a single head, ``margin_s``
    around each detection. An occupancy without any detection for ``timeout_s``
    (an exit detection that never came) ends ``margin_s`` after its last
    detection, so the tare does not freeze for ever.

    Causal in stream time with two heads: for a block ending at ``end_ns`` only
    detections stamped before ``end_ns`` matter, so the live conditioning node
    (detections arrive before the block that follows them) and ``wim-estimate``
    (detections fed in stamp order before each block) decide alike.
    """

    def __init__(self, site: SiteInfo, *, margin_s: float = 0.5, timeout_s: float = 30.0
                 ) -> None:
        for name, value in (("margin_s", margin_s), ("timeout_s", timeout_s)):
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"occupancy.{name}", f"must be finite and >= 0, got {value}")
        heads = sorted(site.counter_heads_x_m.items(), key=lambda kv: kv[1])
        if not heads:
            raise ConfigError("site.counter_heads_x_m", "needs at least one counter head")
        self.entry_head, self.exit_head = heads[0][0], heads[-1][0]
        self.margin_ns = round(margin_s * 1e9)
        self.timeout_ns = round(timeout_s * 1e9)
        self._spans: deque[tuple[int, int]] = deque(maxlen=64)  # closed [start, end)
        self._open_from: int | None = None
        self._n_in = self._n_out = 0
        self._last_det_ns = 0

    def add(self, det: AxleDetection) -> None:
        """Count one detection (heads other than entry and exit are ignored)."""
        if self.entry_head == self.exit_head:
            if det.head == self.entry_head:
                self._spans.append((det.stamp_ns - self.margin_ns, det.stamp_ns + self.margin_ns))
            return
        if det.head == self.entry_head:
            if self._open_from is None:
                self._open_from = det.stamp_ns
                self._n_in = self._n_out = 0
            self._n_in = max(self._n_in, det.axle_index + 1)
        elif det.head == self.exit_head and self._open_from is not None:
            self._n_out = max(self._n_out, det.axle_index + 1)
        else:
            return
        self._last_det_ns = max(self._last_det_ns, det.stamp_ns)
        if self._n_out >= self._n_in:
            self._close(det.stamp_ns)

    def clear(self, start_ns: int, end_ns: int) -> bool:
        """True when no axle can be on the section during ``[start_ns, end_ns)``."""
        if self._open_from is not None and end_ns - self._last_det_ns > self.timeout_ns:
            self._close(self._last_det_ns)
        if self._open_from is not None and self._open_from < end_ns:
            return False
        return not any(a < end_ns and b > start_ns for a, b in self._spans)

    def _close(self, last_ns: int) -> None:
        assert self._open_from is not None
        self._spans.append((self._open_from, last_ns + self.margin_ns))
        self._open_from = None
