"""Typed records of the WIM contract, independent of ROS.

Every quantity is SI: forces in N, lengths in m, speeds in m/s, times in integer
nanoseconds (``*_ns``, ROS time: wall or simulated clock) or seconds (``*_s``).
Positions ``x_m`` are along the track in the site frame ``wim_site``: x = 0 at
the centre of the first instrumented sleeper, positive in the direction of
travel, sleeper centres every ``TrackInfo.sleeper_spacing_m`` (0.6 m on the
benchmark site).

These classes are what the cores exchange; ``wim_msgs_py.convert`` maps each of
them to and from standard ROS 2 messages.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from wim_msgs_py.errors import RecordError
from wim_msgs_py.vocabulary import (
    AlarmKind,
    BeamType,
    ChannelKind,
    ImpactStatus,
    NotWeighedReason,
    PassageStatus,
    Rail,
    Severity,
    WheelClass,
)

RAILS = tuple(r.value for r in Rail)
BEAM_TYPES = tuple(b.value for b in BeamType)
G_MPS2 = 9.80665  # standard gravity: mass (kg) = load (N) / G_MPS2
CHANNEL_KINDS = tuple(k.value for k in ChannelKind)
SEVERITIES = tuple(s.value for s in Severity)
ALARM_KINDS = tuple(k.value for k in AlarmKind)
_UNITS = {ChannelKind.LOAD_CELL: "N", ChannelKind.BENDING_STRAIN: "1",
          ChannelKind.SHEAR_STRAIN: "1"}
# Sane bounds of a site description, checked before it is believed: a measuring
# section is metres long, its acquisition at most a MHz.
MAX_SITE_EXTENT_M = 10_000.0
MAX_SAMPLE_RATE_HZ = 1e6
MAX_CHANNELS = 4096


@dataclass(frozen=True)
class ChannelInfo:
    """One measuring channel of the site.

    Attributes
    ----------
    name : channel name as it appears in every sample block, e.g. ``lc_l_03``.
    x_m : position of the sleeper centre or gauge along the track, site frame (m).
    rail : ``left`` or ``right``.
    kind : ``load_cell`` (rail-seat force, N), ``bending_strain`` (rail-foot
        longitudinal strain, 1) or ``shear_strain`` (web shear strain, 1).
    unit : ``N`` for load cells, ``1`` (dimensionless strain) for gauges.
    range : full-scale range of the sensor in its unit (load cells: N).
    """

    name: str
    x_m: float
    rail: str = "left"
    kind: str = "load_cell"
    unit: str = "N"
    range: float = 100e3

    def __post_init__(self) -> None:
        if not self.name or "," in self.name or " " in self.name:
            raise RecordError("channel.name", f"must be a non-empty word, got {self.name!r}")
        if self.rail not in RAILS:
            raise RecordError(f"channel {self.name}.rail", f"must be one of {RAILS}")
        if self.kind not in CHANNEL_KINDS:
            raise RecordError(f"channel {self.name}.kind", f"must be one of {CHANNEL_KINDS}")
        if not abs(self.x_m) <= MAX_SITE_EXTENT_M:
            raise RecordError(f"channel {self.name}.x_m",
                              f"must be finite, within +-{MAX_SITE_EXTENT_M:g} m, got {self.x_m}")
        if not (math.isfinite(self.range) and self.range > 0):
            raise RecordError(f"channel {self.name}.range", f"must be finite and > 0, got "
                              f"{self.range}")
        if self.unit != _UNITS[self.kind]:
            raise RecordError(f"channel {self.name}.unit", f"must be {_UNITS[self.kind]!r} for "
                              f"a {self.kind}, got {self.unit!r}")


@dataclass(frozen=True)
class SensorDynamics:
    """The dynamics between the true quantity and a recorded sample.

    ``bandwidth_hz`` is the natural frequency f_n = omega_n / 2 pi of the
    second-order G(s) = omega_n^2 / (s^2 + 2 zeta omega_n s + omega_n^2) of the
    seed's eq. 11; ``None`` means infinite bandwidth.
    """

    bandwidth_hz: float | None = 20.0
    zeta: float = 0.7

    def __post_init__(self) -> None:
        if self.bandwidth_hz is not None and not (
                math.isfinite(self.bandwidth_hz) and self.bandwidth_hz > 0):
            raise RecordError("sensor.bandwidth_hz", "must be finite and > 0, or None "
                              f"(infinite), got {self.bandwidth_hz}")
        if not (math.isfinite(self.zeta) and self.zeta > 0):
            raise RecordError("sensor.zeta", f"must be finite and > 0, got {self.zeta}")


def check_positive(path: str, value: float) -> None:
    """Raise RecordError naming ``path`` unless ``value`` is a finite number > 0."""
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise RecordError(path, f"must be a finite number > 0, got {value!r}")


def check_nonneg(path: str, value: float) -> None:
    """Raise RecordError naming ``path`` unless ``value`` is a finite number >= 0."""
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
        raise RecordError(path, f"must be a finite number >= 0, got {value!r}")


@dataclass(frozen=True)
class RailParams:
    """Rail section and material (defaults: UIC 60 / 60E1, seed Table 2).

    Attributes
    ----------
    E_pa : Young's modulus (Pa). I_m4 : second moment of area (m^4). A_m2 : area (m^2).
    mass_per_m_kg : mass per length (kg/m). G_pa : shear modulus (Pa).
    kappa : Timoshenko shear coefficient (1). height_m : rail height (m).
    foot_distance_m : neutral axis to the bottom of the foot (m), for foot bending strain.
    web_thickness_m : web thickness t (m). first_moment_m3 : first moment Q of the area on
        one side of the neutral axis (m^3); web shear strain = V Q / (I t G).
    beam : ``euler_bernoulli`` or ``timoshenko``.
    alpha_per_s, beta_s : Rayleigh coefficients of the rail, [C] = alpha [M] + beta [K].
    """

    E_pa: float = 200e9
    I_m4: float = 3038e-8
    A_m2: float = 76.70e-4
    mass_per_m_kg: float = 60.21
    G_pa: float = 77e9
    kappa: float = 0.34
    height_m: float = 0.172
    foot_distance_m: float = 0.0809
    web_thickness_m: float = 0.0165
    first_moment_m3: float = 2.4e-4
    beam: str = "euler_bernoulli"
    alpha_per_s: float = 30.0
    beta_s: float = 0.003

    def validate(self, path: str = "rail") -> None:
        """Raise RecordError naming ``path.field`` for any unusable value."""
        for name in ("E_pa", "I_m4", "A_m2", "mass_per_m_kg", "G_pa", "kappa", "height_m",
                     "foot_distance_m", "web_thickness_m", "first_moment_m3"):
            check_positive(f"{path}.{name}", getattr(self, name))
        for name in ("alpha_per_s", "beta_s"):
            check_nonneg(f"{path}.{name}", getattr(self, name))
        if self.beam not in BEAM_TYPES:
            raise RecordError(f"{path}.beam", f"must be one of {BEAM_TYPES}, got {self.beam!r}")

    @property
    def timoshenko(self) -> bool:
        """True for the shear-deformable (Timoshenko) rail."""
        return self.beam == "timoshenko"


@dataclass(frozen=True)
class SupportParams:
    """One rail seat's support (per sleeper, per rail).

    One layer (``kp_n_per_m`` None): sleeper mass ``mi_kg`` lumped at the rail node,
    spring ``kt_n_per_m`` and damper ``ct_ns_per_m`` to the ground (seed Table 2).
    Two layers: pad ``kp_n_per_m``, ``cp_ns_per_m`` between rail and sleeper mass
    ``mi_kg`` (its own DOF); ``kt_n_per_m``, ``ct_ns_per_m`` are then the ballast.
    """

    mi_kg: float = 10.0
    kt_n_per_m: float = 50e6
    ct_ns_per_m: float = 250e3
    kp_n_per_m: float | None = None
    cp_ns_per_m: float | None = None

    @property
    def layers(self) -> int:
        """1 (sleeper pinned to the rail) or 2 (pad, sleeper mass, ballast)."""
        return 1 if self.kp_n_per_m is None else 2

    @property
    def static_stiffness_n_per_m(self) -> float:
        """Vertical stiffness of one support from rail to ground (springs in series)."""
        if self.kp_n_per_m is None:
            return self.kt_n_per_m
        return self.kp_n_per_m * self.kt_n_per_m / (self.kp_n_per_m + self.kt_n_per_m)

    def validate(self, path: str = "support") -> None:
        """Raise RecordError naming ``path.field`` for any unusable value."""
        check_nonneg(f"{path}.mi_kg", self.mi_kg)
        check_positive(f"{path}.kt_n_per_m", self.kt_n_per_m)
        check_nonneg(f"{path}.ct_ns_per_m", self.ct_ns_per_m)
        if (self.kp_n_per_m is None) != (self.cp_ns_per_m is None):
            raise RecordError(f"{path}.cp_ns_per_m",
                              "kp_n_per_m and cp_ns_per_m must be given together (two layers)")
        if self.kp_n_per_m is not None:
            check_positive(f"{path}.kp_n_per_m", self.kp_n_per_m)
            check_nonneg(f"{path}.cp_ns_per_m", self.cp_ns_per_m)
            check_positive(f"{path}.mi_kg", self.mi_kg)


@dataclass(frozen=True)
class TrackInfo:
    """The physical track of a site, as the site description carries it.

    Attributes
    ----------
    rail : `RailParams`, the rail section, material, beam type and damping.
    support : `SupportParams`, one rail seat's support (one or two layers).
    sleeper_spacing_m : distance a between sleeper centres (m); every load cell
        sits on a sleeper, at x = k a (k = 0, 1, ...) in the site frame.

    ``wim_model.track.TrackParams.from_info`` makes the model of it.
    """

    rail: RailParams = field(default_factory=RailParams)
    support: SupportParams = field(default_factory=SupportParams)
    sleeper_spacing_m: float = 0.6

    def __post_init__(self) -> None:
        self.rail.validate("track.rail")
        self.support.validate("track.support")
        check_positive("track.sleeper_spacing_m", self.sleeper_spacing_m)


def check_on_sleepers(channels: tuple[ChannelInfo, ...], sleeper_spacing_m: float,
                      tol_m: float = 1e-6) -> None:
    """Raise RecordError naming the channel unless every load cell sits on a sleeper
    x = k a, k = 0, 1, ... (a = ``sleeper_spacing_m``, within ``tol_m``)."""
    for i, c in enumerate(channels):
        if c.kind != ChannelKind.LOAD_CELL:
            continue
        k = round(c.x_m / sleeper_spacing_m)
        if k < 0 or abs(c.x_m - k * sleeper_spacing_m) > tol_m:
            raise RecordError(
                f"site.channels[{i}].x_m",
                f"load cell {c.name} at {c.x_m} m is not on a sleeper: sleepers are at "
                f"x = k * {sleeper_spacing_m} m, k = 0, 1, ... (track.sleeper_spacing_m)")


def check_in_cribs(bridges: tuple[ShearBridge, ...], sleeper_spacing_m: float) -> None:
    """Raise RecordError naming the bridge unless both its gauges lie in one crib: no
    sleeper centre x = k a (a = ``sleeper_spacing_m``) in [x_a, x_b]."""
    def on_sleeper(k: float) -> bool:
        return abs(k - round(k)) < 1e-9

    for i, b in enumerate(bridges):
        ka, kb = b.x_a_m / sleeper_spacing_m, b.x_b_m / sleeper_spacing_m
        if math.floor(ka) != math.floor(kb) or on_sleeper(ka) or on_sleeper(kb):
            raise RecordError(f"site.impacts.bridges[{i}].x_b_m",
                              f"bridge {b.name} ({b.x_a_m} .. {b.x_b_m} m) spans a sleeper "
                              f"(every {sleeper_spacing_m} m): its gauges must share a crib")


@dataclass(frozen=True)
class ShearBridge:
    """One rail shear bridge: web shear gauges at ``x_a_m`` < ``x_b_m`` (m, site frame) in
    ONE crib (no sleeper between them), wired as one full bridge whose channel ``name``
    reads the difference of the web shear strains, gamma(x_a) - gamma(x_b) (1). With no
    support between the gauges, the statics of that piece of rail make the difference
    proportional to the force of the wheel between them (downward positive).
    ``range`` is the channel's full scale (1)."""

    name: str
    rail: str
    x_a_m: float
    x_b_m: float
    range: float = 1e-3

    def __post_init__(self) -> None:
        if not self.name or "," in self.name or " " in self.name:
            raise RecordError("bridge.name", f"must be a non-empty word, got {self.name!r}")
        path = f"bridge {self.name}"
        if self.rail not in RAILS:
            raise RecordError(f"{path}.rail", f"must be one of {RAILS}")
        if not (abs(self.x_a_m) <= MAX_SITE_EXTENT_M and abs(self.x_b_m) <= MAX_SITE_EXTENT_M
                and self.x_a_m < self.x_b_m):
            raise RecordError(f"{path}.x_a_m", f"needs finite x_a_m < x_b_m within "
                              f"+-{MAX_SITE_EXTENT_M:g} m, got {self.x_a_m}, {self.x_b_m}")
        if not (math.isfinite(self.range) and self.range > 0):
            raise RecordError(f"{path}.range", f"must be finite and > 0, got {self.range}")


@dataclass(frozen=True)
class ImpactChannels:
    """The site's impact channels: rail shear bridges sampled fast enough to see a
    wheel's 2-5 ms strike, on their own block stream (``wim/rail_strain/raw``).

    Attributes
    ----------
    bridges : the bridges, in the order of the block's channels (1..MAX_CHANNELS).
    sample_rate_hz : their sample rate (Hz), e.g. 10 kHz.
    bandwidth_hz : the measuring chain's -3 dB bandwidth (Hz, below half the rate):
        what the samples can hold; the estimator low-passes no higher.
    """

    bridges: tuple[ShearBridge, ...]
    sample_rate_hz: float
    bandwidth_hz: float

    def __post_init__(self) -> None:
        if not 1 <= len(self.bridges) <= MAX_CHANNELS:
            raise RecordError("impacts.bridges", f"must hold 1..{MAX_CHANNELS} bridges, got "
                              f"{len(self.bridges)}")
        names = [b.name for b in self.bridges]
        if len(set(names)) != len(names):
            raise RecordError("impacts.bridges", f"bridge names must be unique, got {names}")
        if not (0 < self.sample_rate_hz <= MAX_SAMPLE_RATE_HZ):
            raise RecordError("impacts.sample_rate_hz", f"must be in (0, "
                              f"{MAX_SAMPLE_RATE_HZ:g}] Hz, got {self.sample_rate_hz}")
        if not (math.isfinite(self.bandwidth_hz)
                and 0 < self.bandwidth_hz < 0.5 * self.sample_rate_hz):
            raise RecordError("impacts.bandwidth_hz", f"must be > 0 and below half the "
                              f"sample rate, got {self.bandwidth_hz}")

    @property
    def channel_names(self) -> tuple[str, ...]:
        """The block channels of ``wim/rail_strain/raw``, in order."""
        return tuple(b.name for b in self.bridges)

    def on_rail(self, rail: str) -> tuple[ShearBridge, ...]:
        """The bridges of ``rail``, in increasing x."""
        return tuple(sorted((b for b in self.bridges if b.rail == rail), key=lambda b: b.x_a_m))


@dataclass(frozen=True)
class SiteInfo:
    """Static description of one measuring site (published transient-local).

    ``counter_heads_x_m`` maps an axle-counter head id (e.g. ``entry``,
    ``exit``) to its position; ``rfid_x_m`` is the RFID reader position.
    The track is given either by its physical parameters ``track`` or, as a
    shorthand, by the name ``track_preset`` of a documented parameter set
    (``wim_model.track.track_preset``): exactly one of the two is not None.
    ``impacts`` declares the impact channels (rail shear bridges on their own stream),
    None when the site has none: then no wheel is measured (which is not "round").
    """

    site_id: str
    channels: tuple[ChannelInfo, ...]
    sample_rate_hz: float
    sensor: SensorDynamics = field(default_factory=SensorDynamics)
    counter_heads_x_m: dict[str, float] = field(default_factory=dict)
    rfid_x_m: float = 0.0
    track_preset: str | None = "paper"
    track: TrackInfo | None = None
    impacts: ImpactChannels | None = None

    def __post_init__(self) -> None:
        if not self.site_id or "/" in self.site_id or " " in self.site_id:
            raise RecordError("site.site_id", f"must be a non-empty word without '/', got "
                              f"{self.site_id!r}")
        if not 1 <= len(self.channels) <= MAX_CHANNELS:
            raise RecordError("site.channels", f"must hold 1..{MAX_CHANNELS} channels, got "
                              f"{len(self.channels)}")
        names = [c.name for c in self.channels]
        if len(set(names)) != len(names):
            raise RecordError("site.channels", f"channel names must be unique, got {names}")
        if not (0 < self.sample_rate_hz <= MAX_SAMPLE_RATE_HZ):
            raise RecordError("site.sample_rate_hz", f"must be in (0, {MAX_SAMPLE_RATE_HZ:g}] "
                              f"Hz, got {self.sample_rate_hz}")
        for head, x in self.counter_heads_x_m.items():
            if not head or not abs(x) <= MAX_SITE_EXTENT_M:
                raise RecordError(f"site.counter_heads_x_m.{head}", "must be a named head "
                                  f"within +-{MAX_SITE_EXTENT_M:g} m, got {x}")
        if not abs(self.rfid_x_m) <= MAX_SITE_EXTENT_M:
            raise RecordError("site.rfid_x_m", f"must be finite, within "
                              f"+-{MAX_SITE_EXTENT_M:g} m, got {self.rfid_x_m}")
        if (self.track is None) == (self.track_preset is None):
            raise RecordError("site.track", "give exactly one of track (the physical "
                              "parameters) and track_preset (a preset name)")
        if self.track is not None:
            check_on_sleepers(self.channels, self.track.sleeper_spacing_m)
        if self.impacts is not None:
            clash = set(self.impacts.channel_names) & set(names)
            if clash:
                raise RecordError("site.impacts.bridges", f"names {sorted(clash)} are also "
                                  "load-cell stream channels")
            if self.track is not None:
                check_in_cribs(self.impacts.bridges, self.track.sleeper_spacing_m)

    @property
    def channel_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.channels)


@dataclass(frozen=True, eq=False)
class SampleBlock:
    """A block of consecutive samples of all channels.

    Attributes
    ----------
    stamp_ns : acquisition time of the first sample (ns).
    rate_hz : sample rate (Hz); sample k was taken at stamp_ns + k / rate_hz.
    channels : channel names, one per row of ``data``.
    data : array, shape (n_channels, n_samples), float64, in the channels' units.

    There is no sequence number (no standard message field carries one): a
    missing block shows as a gap in time, see ``gap_samples``.
    """

    stamp_ns: int
    rate_hz: float
    channels: tuple[str, ...]
    data: np.ndarray

    def __post_init__(self) -> None:
        data = np.asarray(self.data, dtype=np.float64)
        if data.ndim != 2:
            raise RecordError("block.data", f"must be 2-D (channels, samples), got {data.ndim}-D")
        if data.shape[0] != len(self.channels):
            raise RecordError(
                "block.data",
                f"has {data.shape[0]} rows for {len(self.channels)} channel names",
            )
        if data.shape[1] == 0:
            raise RecordError("block.data", "holds no samples")
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise RecordError("block.rate_hz", f"must be finite and > 0, got {self.rate_hz}")
        object.__setattr__(self, "data", data)
        object.__setattr__(self, "channels", tuple(self.channels))

    @property
    def n_samples(self) -> int:
        return int(self.data.shape[1])

    @property
    def end_ns(self) -> int:
        """Time of the sample after the last one (ns): the next block's stamp."""
        return self.stamp_ns + round(self.n_samples * 1e9 / self.rate_hz)

    def gap_samples(self, previous: SampleBlock) -> int:
        """Samples missing between ``previous`` and this block (0: contiguous).

        Negative when the blocks overlap. Rounded to whole samples, so stamps
        rounded to the ns still count as contiguous.
        """
        return round((self.stamp_ns - previous.end_ns) * self.rate_hz / 1e9)

    def data_for(self, channels: tuple[str, ...], rate_hz: float) -> np.ndarray:
        """``data`` with its rows in the order of ``channels`` (a view when the
        order already fits), shape (len(channels), n_samples).

        Raises ``RecordError`` when the rate is not ``rate_hz`` or the channel set is
        not ``channels``: what a consumer of a site's blocks must refuse.
        """
        if not math.isclose(self.rate_hz, rate_hz, rel_tol=1e-9):
            raise RecordError("block.rate_hz", f"is {self.rate_hz} Hz, site rate {rate_hz} Hz")
        if self.channels == channels:
            return self.data
        if sorted(self.channels) != sorted(channels):
            raise RecordError("block.channels", f"{list(self.channels)} do not match the "
                              f"site's {list(channels)}")
        return self.data[[self.channels.index(n) for n in channels]]

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, SampleBlock):
            return NotImplemented
        return (
            self.stamp_ns == other.stamp_ns
            and self.rate_hz == other.rate_hz
            and self.channels == other.channels
            and np.array_equal(self.data, other.data, equal_nan=True)
        )


@dataclass(frozen=True)
class AxleDetection:
    """One axle passing one axle-counter head.

    ``axle_index`` is the head's own 0-based count within the current train
    (reset when the counter sees the section clear).
    """

    stamp_ns: int
    head: str
    axle_index: int

    def __post_init__(self) -> None:
        if self.axle_index < 0:
            raise RecordError("detection.axle_index", "must be >= 0")
        if not self.head:
            raise RecordError("detection.head", "must be a non-empty id")


@dataclass(frozen=True)
class VehicleRead:
    """One RFID tag read: a vehicle passing the reader, plus its measured speed.

    ``axle_offsets_m`` are the nominal axle positions from the vehicle's front
    buffer (m, increasing); ``position`` is the vehicle's 0-based place in the
    train as read.
    """

    stamp_ns: int
    vehicle_id: str
    vehicle_type: str
    position: int
    length_m: float
    axle_offsets_m: tuple[float, ...]
    speed_mps: float

    def __post_init__(self) -> None:
        offs = tuple(float(o) for o in self.axle_offsets_m)
        object.__setattr__(self, "axle_offsets_m", offs)
        if not offs:
            raise RecordError(f"vehicle {self.vehicle_id}.axle_offsets_m", "is empty")
        if not all(math.isfinite(o) for o in offs):
            raise RecordError(f"vehicle {self.vehicle_id}.axle_offsets_m", "must be finite")
        if any(b <= a for a, b in itertools.pairwise(offs)):
            raise RecordError(f"vehicle {self.vehicle_id}.axle_offsets_m", "must increase")
        if not (math.isfinite(self.length_m) and self.length_m > 0):
            raise RecordError(f"vehicle {self.vehicle_id}.length_m", "must be > 0")
        if not math.isfinite(self.speed_mps):
            raise RecordError(f"vehicle {self.vehicle_id}.speed_mps", "must be finite")


@dataclass(frozen=True)
class Alarm:
    """One alarm raised on a passage, with the numbers behind it.

    ``kind`` is one of ``ALARM_KINDS`` (`wim_msgs_py.vocabulary.AlarmKind`);
    ``severity`` one of ``SEVERITIES``; ``subject`` names what it is about
    (``axle 5``, ``vehicle 31 80 ...``); ``value`` and ``limit`` are in ``unit``.
    """

    kind: str
    severity: str
    subject: str
    value: float
    limit: float
    unit: str
    message: str
    passage_id: str = ""

    def __post_init__(self) -> None:
        if self.severity not in SEVERITIES:
            raise RecordError("alarm.severity", f"must be one of {SEVERITIES}")
        if self.kind not in ALARM_KINDS:
            raise RecordError("alarm.kind", f"must be one of {ALARM_KINDS}, got {self.kind!r}")


@dataclass(frozen=True)
class AxleResult:
    """The estimate of one axle.

    ``load_n`` is the static axle load (both wheels, N) and ``std_n`` its
    standard error; ``left_n``/``right_n`` are wheel loads when both rails are
    instrumented (else ``None``). ``stamp_ns`` is when the axle passed the
    middle of the instrumented section. ``flags`` hold low-confidence reasons.
    """

    index: int
    vehicle_index: int
    bogie_index: int
    load_n: float
    std_n: float
    speed_mps: float
    stamp_ns: int
    left_n: float | None = None
    right_n: float | None = None
    flags: tuple[str, ...] = ()

    @property
    def load_t(self) -> float:
        """Axle load expressed as a mass in tonnes (g = 9.80665 m/s^2)."""
        return self.load_n / (G_MPS2 * 1000.0)


@dataclass(frozen=True)
class GroupResult:
    """The sum over a group of axles: a bogie, a vehicle or the train.

    ``kind`` is ``bogie``, ``vehicle`` or ``train``; ``vehicle_id`` is the RFID
    id (empty for the train); ``axles`` the axle indices summed.
    """

    kind: str
    index: int
    vehicle_id: str
    axles: tuple[int, ...]
    load_n: float
    std_n: float

    @property
    def mass_kg(self) -> float:
        return self.load_n / G_MPS2


@dataclass(frozen=True)
class WheelResult:
    """What the impact channels (rail shear bridges) say about one wheel.

    ``axle_index`` is the axle's index in the train (``AxleResult.index``),
    ``vehicle_axle`` its 0-based place within its vehicle ``vehicle_index``
    (RFID id ``vehicle_id``, ``""`` without a layout); ``rail`` the wheel's side.
    ``peak_force_n`` is the largest wheel-rail force read (N), ``static_load_n`` the
    weighed static wheel load Q (N) and ``dynamic_ratio`` = peak / Q; ``n_impacts``
    strikes were seen, successive ones ``impact_spacing_m`` apart per revolution (m,
    NaN with fewer than two); ``wheel_class`` a `WheelClass`; ``flat_length_m`` and
    ``flat_length_std_m`` the flat's length and its standard error (m, NaN unless
    ``flat``); ``coverage`` the fraction of the impact zone where the wheel was read
    alone (0..1). A ``not_read`` wheel has no peak, ratio or impacts (NaN, 0): it
    was not measured, which is not ``round``.
    """

    axle_index: int
    vehicle_index: int
    vehicle_id: str
    vehicle_axle: int
    rail: str
    wheel_class: str
    peak_force_n: float
    static_load_n: float
    dynamic_ratio: float
    n_impacts: int
    impact_spacing_m: float
    flat_length_m: float
    flat_length_std_m: float
    coverage: float

    def __post_init__(self) -> None:
        path = f"wheel {self.axle_index}/{self.rail}"
        for name in ("axle_index", "vehicle_index", "vehicle_axle", "n_impacts"):
            if getattr(self, name) < 0:
                raise RecordError(f"{path}.{name}", f"must be >= 0, got {getattr(self, name)}")
        if self.rail not in RAILS:
            raise RecordError(f"{path}.rail", f"must be one of {RAILS}, got {self.rail!r}")
        if self.wheel_class not in WheelClass._value2member_map_:
            raise RecordError(f"{path}.wheel_class", f"must be one of {list(WheelClass)}, got "
                              f"{self.wheel_class!r}")
        if not 0.0 <= self.coverage <= 1.0:
            raise RecordError(f"{path}.coverage", f"must be in [0, 1], got {self.coverage}")
        read = self.wheel_class != WheelClass.NOT_READ
        if read and not (math.isfinite(self.peak_force_n) and math.isfinite(self.dynamic_ratio)
                         and math.isfinite(self.static_load_n) and self.static_load_n > 0):
            raise RecordError(f"{path}.peak_force_n", "a read wheel needs a finite peak, "
                              "ratio and static load > 0")
        if not read and (self.n_impacts or math.isfinite(self.peak_force_n)):
            raise RecordError(f"{path}.peak_force_n", "a not_read wheel has no peak (NaN) "
                              "and no impacts")
        if self.wheel_class != WheelClass.FLAT and math.isfinite(self.flat_length_m):
            raise RecordError(f"{path}.flat_length_m", "must be NaN unless the wheel is flat")
        for name in ("flat_length_m", "flat_length_std_m", "impact_spacing_m"):
            v = getattr(self, name)
            if not (math.isnan(v) or (math.isfinite(v) and v >= 0)):
                raise RecordError(f"{path}.{name}", f"must be NaN or finite >= 0, got {v}")


@dataclass(frozen=True)
class PassageReport:
    """Everything the estimator produces for one train passage.

    ``status`` is ``weighed`` (the loads are the estimate) or ``not_weighed``: the
    train was seen but its loads could not be trusted, ``reason`` says why (a
    ``NotWeighedReason``), and ``axles``, ``bogies`` and ``vehicles`` are empty,
    the train's load NaN. Every train the counter saw gets one report.

    ``impact_status`` (an `ImpactStatus`) says whether the wheels were measured by
    impact channels; when ``measured``, ``wheels`` holds one `WheelResult` per axle
    and rail with impact channels (axle order, left before right), else it is empty.
    """

    passage_id: str
    site_id: str
    start_ns: int
    end_ns: int
    mode: str
    speed_mps: float
    axles: tuple[AxleResult, ...]
    bogies: tuple[GroupResult, ...]
    vehicles: tuple[GroupResult, ...]
    train: GroupResult
    fit_rms_n: float
    fit_quality: float
    flags: tuple[str, ...] = ()
    alarms: tuple[Alarm, ...] = ()
    status: str = "weighed"
    reason: str = ""
    impact_status: str = ImpactStatus.NO_IMPACT_CHANNELS
    wheels: tuple[WheelResult, ...] = ()

    def __post_init__(self) -> None:
        if self.status not in PassageStatus._value2member_map_:
            raise RecordError("passage_report.status", f"must be one of {list(PassageStatus)}, "
                              f"got {self.status!r}")
        if self.status == PassageStatus.NOT_WEIGHED:
            if self.reason not in NotWeighedReason._value2member_map_:
                raise RecordError("passage_report.reason", f"must be one of "
                                  f"{list(NotWeighedReason)}, got {self.reason!r}")
        elif self.reason:
            raise RecordError("passage_report.reason", "must be empty for a weighed train")
        self._check_wheels()

    def _check_wheels(self) -> None:
        """The impact status and the wheels agree with each other and with the axles."""
        if self.impact_status not in ImpactStatus._value2member_map_:
            raise RecordError("passage_report.impact_status", f"must be one of "
                              f"{list(ImpactStatus)}, got {self.impact_status!r}")
        weighed = self.status == PassageStatus.WEIGHED
        if (self.impact_status == ImpactStatus.NOT_WEIGHED and weighed) or (
                self.impact_status == ImpactStatus.MEASURED and not weighed):
            raise RecordError("passage_report.impact_status", f"cannot be "
                              f"{self.impact_status} for a {self.status} train")
        if self.impact_status != ImpactStatus.MEASURED:
            if self.wheels:
                raise RecordError("passage_report.wheels", f"must be empty when "
                                  f"impact_status is {self.impact_status}")
            return
        seen = set()
        for i, w in enumerate(self.wheels):
            if not w.axle_index < len(self.axles):
                raise RecordError(f"passage_report.wheels[{i}].axle_index",
                                  f"must index axles (0..{len(self.axles) - 1})")
            if w.vehicle_index != self.axles[w.axle_index].vehicle_index:
                raise RecordError(f"passage_report.wheels[{i}].vehicle_index",
                                  f"must be its axle's, {self.axles[w.axle_index].vehicle_index}")
            if (w.axle_index, w.rail) in seen:
                raise RecordError(f"passage_report.wheels[{i}]",
                                  f"repeats the wheel {w.axle_index} {w.rail}")
            seen.add((w.axle_index, w.rail))


HEALTH_LEVELS = ("ok", "warn", "error", "stale")


@dataclass(frozen=True)
class HealthStatus:
    """The health of one node or channel, one ``DiagnosticStatus`` on ``/diagnostics``.

    ``name`` is hierarchical, e.g. ``wim/site_a/conditioning/lc_l_03``;
    ``level`` one of ``HEALTH_LEVELS``; ``values`` ordered (key, value) text
    pairs, e.g. ``(("nan_samples", "0"), ("missing_blocks", "2"))``.
    """

    name: str
    level: str
    message: str
    hardware_id: str = ""
    values: tuple[tuple[str, str], ...] = ()

    def __post_init__(self) -> None:
        if not self.name:
            raise RecordError("health.name", "must be non-empty")
        if self.level not in HEALTH_LEVELS:
            raise RecordError(f"health {self.name}.level", f"must be one of {HEALTH_LEVELS}")
        object.__setattr__(self, "values", tuple((str(k), str(v)) for k, v in self.values))


@dataclass(frozen=True)
class AxleTruth:
    """What the simulator knows about one axle of a train (ground truth).

    ``offset_m`` is from the train's front buffer; ``load_n`` the static axle
    load (both wheels) and ``left_n``/``right_n`` the static wheel loads (N);
    ``stamp_ns`` is when the axle passes x = 0; ``flat_left_m``/``flat_right_m``
    the wheel-flat lengths (m, 0 when the wheel is round).
    """

    index: int
    vehicle_index: int
    offset_m: float
    load_n: float
    left_n: float
    right_n: float
    stamp_ns: int
    flat_left_m: float = 0.0
    flat_right_m: float = 0.0


@dataclass(frozen=True)
class TrainTruth:
    """Ground truth of one simulated train passage (published on ``wim/truth``).

    ``stamp_ns`` is when the front buffer passes x = 0, where the speed is
    ``speed_mps`` and the (constant) acceleration ``accel_mps2``;
    ``vehicle_ids`` are the RFID ids in train order.
    """

    train_id: str
    site_id: str
    stamp_ns: int
    speed_mps: float
    accel_mps2: float
    vehicle_ids: tuple[str, ...]
    axles: tuple[AxleTruth, ...]

    def __post_init__(self) -> None:
        for i, a in enumerate(self.axles):
            if a.index != i:
                raise RecordError(f"truth.axles[{i}].index", f"must be {i}, got {a.index}")
            if not (0 <= a.vehicle_index < len(self.vehicle_ids)):
                raise RecordError(
                    f"truth.axles[{i}].vehicle_index",
                    f"must index vehicle_ids (0..{len(self.vehicle_ids) - 1})",
                )


def truth_in(truths: Sequence[TrainTruth], start_ns: int, end_ns: int) -> TrainTruth | None:
    """The one train whose front buffer passed x = 0 in ``[start_ns, end_ns)`` (a
    report's window: ``PassageReport.start_ns``, ``end_ns``), else None (none, or
    more than one: a window cannot say which).

    The one rule that matches a report to the simulator's truth, offline and live.
    """
    found = [t for t in truths if start_ns <= t.stamp_ns < end_ns]
    return found[0] if len(found) == 1 else None


@dataclass(frozen=True)
class FilterSpec:
    """The digital filter the conditioning applies to every channel, declared so
    the estimator's basis applies the same one.

    Causal IIR at the block's sample rate, as second-order sections, in this
    order: every notch, then the low-pass; from rest for the basis, carried
    across blocks in the conditioning (``wim_estimator.conditioning``).

    Attributes
    ----------
    lowpass_hz : -3 dB cut-off of a Butterworth low-pass (Hz); None = no low-pass.
    lowpass_order : order of that Butterworth (1..12).
    notch_hz : centre frequencies of second-order notches (Hz), e.g. ``(50.0,)``.
    notch_q : quality factor of every notch (centre frequency / -3 dB width).
    """

    lowpass_hz: float | None = None
    lowpass_order: int = 4
    notch_hz: tuple[float, ...] = ()
    notch_q: float = 30.0

    def __post_init__(self) -> None:
        if self.lowpass_hz is not None and not (
            math.isfinite(self.lowpass_hz) and self.lowpass_hz > 0
        ):
            raise RecordError("filter.lowpass_hz", f"must be > 0 or None, got {self.lowpass_hz}")
        if int(self.lowpass_order) != self.lowpass_order or not 1 <= self.lowpass_order <= 12:
            raise RecordError("filter.lowpass_order", f"must be 1..12, got {self.lowpass_order}")
        notches = tuple(float(f) for f in self.notch_hz)
        if any(not (math.isfinite(f) and f > 0) for f in notches):
            raise RecordError("filter.notch_hz", f"must be frequencies > 0, got {notches}")
        if not (math.isfinite(self.notch_q) and self.notch_q > 0):
            raise RecordError("filter.notch_q", f"must be > 0, got {self.notch_q}")
        object.__setattr__(self, "notch_hz", notches)
        object.__setattr__(self, "lowpass_order", int(self.lowpass_order))

    @property
    def is_identity(self) -> bool:
        """True when the spec filters nothing."""
        return self.lowpass_hz is None and not self.notch_hz
