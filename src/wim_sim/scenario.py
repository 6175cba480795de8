"""YAML scenarios: one file says everything a simulated passage needs.

``load_scenario(path_or_name, overrides)`` reads a file (or a shipped scenario
by name, see ``shipped_scenarios()``), applies dotted-path overrides, validates
every field and returns a frozen ``Scenario``. Every error names the field path
and what is wrong (``ScenarioError``); unknown keys are rejected with the
closest known names suggested. The schema, with defaults, is documented in
``docs/sim-output.md`` ("Scenario files") and shown by ``scenarios/paper-8.yaml``.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import difflib
import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from wim_model.dynamics import MODELS
from wim_model.irregularity import PSDS
from wim_model.track import BEAM_TYPES
from wim_model.vehicles import Train, Vehicle, WheelFlat, paper8_train
from wim_msgs_py.errors import RecordError
from wim_msgs_py.records import G_MPS2, RAILS, SensorDynamics
from wim_sim.errors import ScenarioError
from wim_sim.sensors import NOISE_KINDS, LoadCellSpec, StrainGaugeSpec

LAYOUTS = ("one-rail", "two-rail")
VEHICLE_TYPES = ("shimmns", "sgns", "passenger_coach", "loco_bobo", "loco_coco")
LOCOMOTIVES = ("loco_bobo", "loco_coco")  # the reference loads: no flats, balanced
FREIGHT_TYPES = ("shimmns", "sgns")  # wagons whose load is given: a state or 4 axle loads
FREIGHT_LOADS = ("empty", "part", "loaded")
TRAIN_PRESETS = ("paper-8",)
GAUGE_KINDS = ("bending_strain", "shear_strain")
DEFAULT_START_NS = 1_767_225_600_000_000_000  # 2026-01-01T00:00:00Z


@dataclass(frozen=True)
class TrackSpec:
    """Track: ``preset`` of ``wim_model.track``; ``perturb`` (lo, hi) fraction or None."""

    preset: str = "paper"
    perturb: tuple[float, float] | None = None
    elements_per_bay: int | None = None
    beam: str | None = None


@dataclass(frozen=True)
class FlatSpec:
    """A wheel flat on one wheel: ``axle`` within its vehicle (0-based), ``side``."""

    axle: int
    side: str
    length_m: float
    angle_deg: float = 0.0


@dataclass(frozen=True)
class VehicleSpec:
    """One vehicle of the catalogue.

    ``load`` is ``empty``/``part``/``loaded`` for a freight wagon (Shimmns, Sgns) unless
    ``axle_loads_t`` (static axle loads, t) is given; ``left_share`` is the fraction of each axle
    load on the left wheel (one value for all axles or one per axle).
    """

    type: str
    vehicle_id: str
    load: str | None = None
    axle_loads_t: tuple[float, ...] | None = None
    left_share: tuple[float, ...] | None = None
    flats: tuple[FlatSpec, ...] = ()


@dataclass(frozen=True)
class TrainSpec:
    """A train preset name, or the list of vehicles from the front."""

    preset: str | None = "paper-8"
    vehicles: tuple[VehicleSpec, ...] = ()


@dataclass(frozen=True)
class MotionSpec:
    """Speed v0 (m/s) and constant acceleration (m/s^2, < 0 brakes).

    ``x_front0_m``: front buffer at t = 0 (site frame); None places it
    ``lead_in_m`` before the first of the RFID reader and the counter heads.
    ``stop_s``: a braking train that stops stands this long (s), then moves off with
    ``restart_accel_mps2`` (> 0 on, < 0 back: a reversing train); None: it stays.
    """

    speed_mps: float = 20.0
    accel_mps2: float = 0.0
    x_front0_m: float | None = None
    lead_in_m: float = 5.0
    stop_s: float | None = None
    restart_accel_mps2: float = 0.0


@dataclass(frozen=True)
class IrregularitySpec:
    """Vertical rail profile: ``psd`` name (None = smooth rail) and its own seed."""

    psd: str | None = None
    seed: int | None = None


@dataclass(frozen=True)
class GaugeSpec:
    """One rail strain gauge at ``x_m`` (site frame) of ``kind`` on ``rail``."""

    x_m: float
    kind: str
    rail: str = "left"


@dataclass(frozen=True)
class ImpactBridgesSpec:
    """Rail shear bridges for wheel impacts, on every instrumented rail: one in each of
    ``n_cribs`` consecutive cribs from the sleeper at ``first_sleeper_x_m`` (m, site frame),
    gauges ``inset_m`` from the sleepers, sampled at ``sample_rate_hz`` through a
    second-order chain of ``bandwidth_hz`` (zeta 0.7), Gaussian noise of ``noise_ue``
    microstrain rms per gauge (a bridge reads the difference of two: sqrt(2) of it).
    The defaults are the ones ``wim-bench flats`` measures: 20 cribs (12 m, four wheel
    circumferences: a flat strikes four times, and two read strikes a whole number of
    revolutions apart are what tells it from the rail at 40 m/s) from x = -1.8 m, 5 cm,
    10 kHz, 1 microstrain."""

    n_cribs: int = 20
    first_sleeper_x_m: float = -1.8
    inset_m: float = 0.05
    sample_rate_hz: float = 10_000.0
    bandwidth_hz: float = 2_000.0
    noise_ue: float = 1.0
    range_strain: float = 1e-3


@dataclass(frozen=True)
class SensorsSpec:
    """Sensor layout and the measuring chain of each channel kind."""

    layout: str = "one-rail"
    rail: str = "left"
    n_sleepers: int = 10
    load_cell: LoadCellSpec = field(default_factory=LoadCellSpec)
    strain_gauge: StrainGaugeSpec = field(default_factory=StrainGaugeSpec)
    strain_gauges: tuple[GaugeSpec, ...] = ()
    impact_bridges: ImpactBridgesSpec | None = None

    @property
    def rails(self) -> tuple[str, ...]:
        return RAILS if self.layout == "two-rail" else (self.rail,)

    @property
    def sample_rate_hz(self) -> float:
        return self.load_cell.sample_rate_hz


@dataclass(frozen=True)
class CounterSpec:
    """Axle-counter heads (id -> x_m) and the timing jitter (s, 1 sigma)."""

    heads_x_m: Mapping[str, float] = field(default_factory=lambda: {"entry": -10.0, "exit": 15.4})
    jitter_s: float = 1e-4


@dataclass(frozen=True)
class RfidSpec:
    """RFID reader position and the error of its speed (bias and 1-sigma, % of speed)."""

    x_m: float = -20.0
    speed_bias_pct: float = 0.0
    speed_sigma_pct: float = 0.0


@dataclass(frozen=True)
class SimSpec:
    """Time step (None = ``auto``: ``wim_model.simulate``'s per-model defaults) and how far
    past the section and the detectors the run goes (m)."""

    dt_s: float | None = None
    end_margin_m: float = 5.0


@dataclass(frozen=True)
class Scenario:
    """A validated scenario; ``source`` is the mapping it was built from (for the copy)."""

    name: str
    seed: int
    start_ns: int
    model: str
    track: TrackSpec
    train: TrainSpec
    motion: MotionSpec
    irregularity: IrregularitySpec
    sensors: SensorsSpec
    counter: CounterSpec
    rfid: RfidSpec
    sim: SimSpec
    description: str = ""
    source: Mapping[str, Any] = field(default_factory=dict, compare=False, repr=False)

    def to_yaml(self) -> str:
        """The scenario as YAML (overrides applied), loadable by ``load_scenario``."""
        return yaml.safe_dump(dict(self.source), sort_keys=False)


# --- reading one mapping with field paths ------------------------------------------------


class _Fields:
    """Typed reads from one mapping; ``close()`` rejects keys that were not read."""

    def __init__(self, data: object, path: str) -> None:
        if data is None:
            data = {}
        if not isinstance(data, Mapping):
            raise ScenarioError(path or "scenario", f"must be a mapping, got {_kind(data)}")
        self.data, self.path, self.seen = data, path, set()

    def at(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def raw(self, key: str, default: object = None) -> Any:
        self.seen.add(key)
        return self.data.get(key, default)

    def has(self, key: str) -> bool:
        return key in self.data

    def number(
        self,
        key: str,
        default: float | None,
        *,
        gt: float | None = None,
        ge: float | None = None,
        le: float | None = None,
        nullable: bool = False,
        integer: bool = False,
    ) -> Any:
        value = self.raw(key, default)
        return _number(value, self.at(key), gt=gt, ge=ge, le=le, nullable=nullable, integer=integer)

    def choice(
        self, key: str, default: str | None, choices: Sequence[str], nullable: bool = False
    ) -> Any:
        value = self.raw(key, default)
        if value is None and nullable:
            return None
        if not isinstance(value, str) or value not in choices:
            return _fail(self.at(key), f"must be one of {', '.join(choices)}, got {value!r}")
        return value

    def text(self, key: str, default: str) -> str:
        value = self.raw(key, default)
        if not isinstance(value, str | int) or isinstance(value, bool):
            return _fail(self.at(key), f"must be a string, got {_kind(value)}")
        return str(value)

    def sub(self, key: str) -> _Fields:
        return _Fields(self.raw(key), self.at(key))

    def items(self, key: str) -> Iterator[tuple[str, object]]:
        value = self.raw(key, [])
        if value is None:
            value = []
        if not isinstance(value, list):
            _fail(self.at(key), f"must be a list, got {_kind(value)}")
        for i, item in enumerate(value):
            yield f"{self.at(key)}.{i}", item

    def close(self) -> None:
        for key in self.data:
            if key not in self.seen:
                near = difflib.get_close_matches(str(key), sorted(self.seen), n=3)
                hint = f"; did you mean {' or '.join(near)}?" if near else ""
                known = ", ".join(sorted(self.seen))
                raise ScenarioError(self.at(str(key)), f"unknown key{hint} (known: {known})")


def _d(cls: type, name: str) -> Any:
    """The default of field ``name`` of spec ``cls``: the one place a scenario default
    is written is its dataclass (the parser reads it from there)."""
    fld = {f.name: f for f in dataclasses.fields(cls)}[name]
    if fld.default_factory is not dataclasses.MISSING:
        return fld.default_factory()
    return fld.default


def _fail(path: str, reason: str) -> Any:
    raise ScenarioError(path, reason)


def _kind(value: object) -> str:
    return "null" if value is None else type(value).__name__


def _number(
    value: object,
    path: str,
    *,
    gt: float | None = None,
    ge: float | None = None,
    le: float | None = None,
    nullable: bool = False,
    integer: bool = False,
) -> Any:
    if value is None and nullable:
        return None
    ok_type = isinstance(value, int) if integer else isinstance(value, int | float)
    if isinstance(value, bool) or not ok_type or not math.isfinite(value):
        want = "an integer" if integer else "a finite number"
        return _fail(path, f"must be {want}{' or null' if nullable else ''}, got {value!r}")
    bounds = [
        (gt, lambda b: value > b, "> "),
        (ge, lambda b: value >= b, ">= "),
        (le, lambda b: value <= b, "<= "),
    ]
    for bound, test, word in bounds:
        if bound is not None and not test(bound):
            return _fail(
                path, f"must be {word}{bound:g}{' or null' if nullable else ''}, got {value!r}"
            )
    return int(value) if integer else float(value)


# --- the sections ------------------------------------------------------------------------


def _track(f: _Fields) -> TrackSpec:
    perturb = f.raw("perturb")
    if perturb is not None:
        path = f.at("perturb")
        if not isinstance(perturb, list) or len(perturb) != 2:
            _fail(path, f"must be [lo, hi] (fractions) or null, got {perturb!r}")
        lo = _number(perturb[0], f"{path}.0", ge=0.0, le=0.9)
        hi = _number(perturb[1], f"{path}.1", ge=lo, le=0.9)
        perturb = (lo, hi)
    spec = TrackSpec(
        preset=f.text("preset", _d(TrackSpec, "preset")),
        perturb=perturb,
        elements_per_bay=f.number("elements_per_bay", None, ge=1, nullable=True, integer=True),
        beam=f.choice("beam", None, BEAM_TYPES, nullable=True),
    )
    f.close()
    return spec


def _flat(f: _Fields) -> FlatSpec:
    spec = FlatSpec(
        axle=f.number("axle", None, ge=0, integer=True),
        side=f.choice("side", "left", RAILS),
        length_m=f.number("length_m", None, gt=0.0, le=0.2),
        angle_deg=f.number("angle_deg", _d(FlatSpec, "angle_deg")),
    )
    f.close()
    return spec


def _shares(value: object, path: str) -> tuple[float, ...] | None:
    if value is None:
        return None
    values = value if isinstance(value, list) else [value]
    return tuple(
        _number(v, f"{path}.{i}" if isinstance(value, list) else path, ge=0.0, le=1.0)
        for i, v in enumerate(values)
    )


def _vehicle(f: _Fields, index: int) -> VehicleSpec:
    kind = f.choice("type", None, VEHICLE_TYPES)
    loads = f.raw("axle_loads_t")
    if loads is not None:
        if not isinstance(loads, list) or not loads:
            _fail(f.at("axle_loads_t"), f"must be a list of axle loads (t), got {loads!r}")
        loads = tuple(
            _number(v, f"{f.at('axle_loads_t')}.{i}", gt=0.0, le=40.0) for i, v in enumerate(loads)
        )
    load = f.choice("load", None, FREIGHT_LOADS, nullable=True)
    if kind in FREIGHT_TYPES and load is None and loads is None:
        load = "loaded"
    if kind not in FREIGHT_TYPES and load is not None:
        _fail(f.at("load"), f"applies to freight wagons {FREIGHT_TYPES} only, not {kind}")
    if load is not None and loads is not None:
        _fail(f.at("load"), "give load or axle_loads_t, not both")
    spec = VehicleSpec(
        type=kind,
        vehicle_id=f.text("id", f"{kind}-{index}"),
        load=load,
        axle_loads_t=loads,
        left_share=_shares(f.raw("left_share"), f.at("left_share")),
        flats=tuple(_flat(_Fields(item, path)) for path, item in f.items("flats")),
    )
    if kind in LOCOMOTIVES:
        for name in ("flats", "left_share"):
            if f.raw(name) is not None:
                _fail(f.at(name), f"applies to wagons and coaches, not {kind} (a locomotive "
                                  "is the catalogue's, of known mass)")
    axles = [fl.axle for fl in spec.flats]
    for i, fl in enumerate(spec.flats):
        if fl.axle > 3:
            _fail(f"{f.at('flats')}.{i}.axle", f"must be 0..3 (4 axles), got {fl.axle}")
        if axles.count(fl.axle) > 1:
            _fail(
                f"{f.at('flats')}.{i}.axle",
                f"axle {fl.axle} has more than one flat (the model takes one flat per axle)",
            )
    if loads is not None and len(loads) != 4:
        _fail(f.at("axle_loads_t"), f"needs 4 axle loads (t), got {len(loads)}")
    if kind not in FREIGHT_TYPES and loads is not None:
        _fail(f.at("axle_loads_t"), f"applies to freight wagons {FREIGHT_TYPES} only, not {kind}")
    if spec.left_share is not None and len(spec.left_share) not in (1, 4):
        _fail(
            f.at("left_share"), f"needs one value or 4 (one per axle), got {len(spec.left_share)}"
        )
    f.close()
    try:  # the catalogue's own rules (e.g. loads too small to carry the bogies)
        build_vehicle(spec)
    except RecordError as e:
        raise ScenarioError(f.path, f"{e.field}: {e.reason}") from e
    return spec


def _train(f: _Fields) -> TrainSpec:
    preset = f.choice("preset", None, TRAIN_PRESETS, nullable=True)
    vehicles = tuple(
        _vehicle(_Fields(item, path), i) for i, (path, item) in enumerate(f.items("vehicles"))
    )
    if preset is not None and vehicles:
        _fail(f.at("vehicles"), "give a preset or a list of vehicles, not both")
    if preset is None and not vehicles:
        if f.has("preset"):
            _fail(f.at("vehicles"), "is empty and no preset is given")
        preset = _d(TrainSpec, "preset")
    ids = [v.vehicle_id for v in vehicles]
    if len(set(ids)) != len(ids):
        _fail(f.at("vehicles"), f"vehicle ids must be unique, got {ids}")
    f.close()
    return TrainSpec(preset=preset, vehicles=vehicles)


def _motion(f: _Fields) -> MotionSpec:
    spec = MotionSpec(
        speed_mps=f.number("speed_mps", _d(MotionSpec, "speed_mps"), ge=0.0, le=100.0),
        accel_mps2=f.number("accel_mps2", _d(MotionSpec, "accel_mps2"), ge=-5.0, le=5.0),
        x_front0_m=f.number("x_front0_m", None, nullable=True),
        lead_in_m=f.number("lead_in_m", _d(MotionSpec, "lead_in_m"), ge=0.0),
        stop_s=f.number("stop_s", None, nullable=True, ge=0.0, le=3600.0),
        restart_accel_mps2=f.number("restart_accel_mps2", 0.0, ge=-5.0, le=5.0),
    )
    if spec.speed_mps == 0.0 and spec.accel_mps2 <= 0.0:
        _fail(f.at("speed_mps"), "is 0 and the train does not accelerate: it never moves")
    if spec.stop_s is not None and (spec.accel_mps2 >= 0.0 or spec.restart_accel_mps2 == 0.0):
        _fail(f.at("stop_s"), "needs a braking train (accel_mps2 < 0) that moves off again "
              "(restart_accel_mps2 other than 0)")
    f.close()
    return spec


def _irregularity(value: object, path: str) -> IrregularitySpec:
    if value is None or value == "none":
        return IrregularitySpec()
    f = _Fields(value, path)
    spec = IrregularitySpec(
        psd=f.choice("psd", "fra-class-6", sorted(PSDS)),
        seed=f.number("seed", None, ge=0, nullable=True, integer=True),
    )
    f.close()
    return spec


def _dynamics(f: _Fields, default: SensorDynamics) -> SensorDynamics:
    return SensorDynamics(
        bandwidth_hz=f.number("bandwidth_hz", default.bandwidth_hz, gt=0.0, nullable=True),
        zeta=f.number("zeta", default.zeta, gt=0.0),
    )


def _chain(f: _Fields, cls: type, range_key: str, rate_hz: float) -> Any:
    spec_args = {
        range_key: f.number(range_key, _d(cls, range_key), gt=0.0),
        "dynamics": _dynamics(f, _d(cls, "dynamics")),
        "noise_pct": f.number("noise_pct", _d(cls, "noise_pct"), ge=0.0),
        "noise": f.choice("noise", _d(cls, "noise"), NOISE_KINDS),
        "bias_pct": f.number("bias_pct", _d(cls, "bias_pct"), ge=0.0),
        "bits": f.number("bits", _d(cls, "bits"), ge=1, nullable=True, integer=True),
        "step": f.number("step", _d(cls, "step"), gt=0.0, nullable=True),
        "sample_rate_hz": rate_hz,
    }
    f.close()
    try:
        return cls(**spec_args)
    except RecordError as e:  # cross-field rules (bits and step)
        raise ScenarioError(f.at(e.field), e.reason) from e


def _gauge(f: _Fields) -> GaugeSpec:
    spec = GaugeSpec(
        x_m=f.number("x_m", None),
        kind=f.choice("kind", None, GAUGE_KINDS),
        rail=f.choice("rail", _d(GaugeSpec, "rail"), RAILS),
    )
    f.close()
    return spec


def _sensors(f: _Fields) -> SensorsSpec:
    rate = f.number("sample_rate_hz", _d(LoadCellSpec, "sample_rate_hz"), gt=0.0, le=1e6)
    spec = SensorsSpec(
        layout=f.choice("layout", _d(SensorsSpec, "layout"), LAYOUTS),
        rail=f.choice("rail", _d(SensorsSpec, "rail"), RAILS),
        n_sleepers=f.number("n_sleepers", _d(SensorsSpec, "n_sleepers"), ge=1, le=100,
                            integer=True),
        load_cell=_chain(f.sub("load_cell"), LoadCellSpec, "range_n", rate),
        strain_gauge=_chain(f.sub("strain_gauge"), StrainGaugeSpec, "range_strain", rate),
        strain_gauges=tuple(_gauge(_Fields(item, path)) for path, item in f.items("strain_gauges")),
        impact_bridges=(None if f.raw("impact_bridges") is None
                        else _bridges(f.sub("impact_bridges"))),
    )
    f.close()
    return spec


def _bridges(f: _Fields) -> ImpactBridgesSpec:
    d = ImpactBridgesSpec()
    rate = f.number("sample_rate_hz", d.sample_rate_hz, gt=0.0, le=1e6)
    spec = ImpactBridgesSpec(
        n_cribs=f.number("n_cribs", d.n_cribs, ge=1, le=200, integer=True),
        first_sleeper_x_m=f.number("first_sleeper_x_m", d.first_sleeper_x_m),
        inset_m=f.number("inset_m", d.inset_m, ge=0.0),
        sample_rate_hz=rate,
        bandwidth_hz=f.number("bandwidth_hz", d.bandwidth_hz, gt=0.0, le=0.45 * rate),
        noise_ue=f.number("noise_ue", d.noise_ue, ge=0.0),
        range_strain=f.number("range_strain", d.range_strain, gt=0.0),
    )
    f.close()
    return spec


def _counter(f: _Fields) -> CounterSpec:
    heads = f.raw("heads", _d(CounterSpec, "heads_x_m"))
    path = f.at("heads")
    if not isinstance(heads, Mapping) or not heads:
        _fail(path, f"must map head ids to positions (m), got {heads!r}")
    spec = CounterSpec(
        heads_x_m={str(k): _number(v, f"{path}.{k}") for k, v in heads.items()},
        jitter_s=f.number("jitter_s", _d(CounterSpec, "jitter_s"), ge=0.0, le=0.1),
    )
    f.close()
    return spec


def _rfid(f: _Fields) -> RfidSpec:
    spec = RfidSpec(
        x_m=f.number("x_m", _d(RfidSpec, "x_m")),
        speed_bias_pct=f.number("speed_bias_pct", _d(RfidSpec, "speed_bias_pct"), ge=-50.0,
                                le=50.0),
        speed_sigma_pct=f.number("speed_sigma_pct", _d(RfidSpec, "speed_sigma_pct"), ge=0.0,
                                 le=50.0),
    )
    f.close()
    return spec


def _sim(f: _Fields) -> SimSpec:
    dt = f.raw("dt_s", "auto")
    dt = None if dt in ("auto", None) else _number(dt, f.at("dt_s"), gt=0.0, le=0.01)
    spec = SimSpec(dt_s=dt,
                   end_margin_m=f.number("end_margin_m", _d(SimSpec, "end_margin_m"), ge=0.0))
    f.close()
    return spec


def _start_ns(value: object, path: str) -> int:
    if value is None:
        return DEFAULT_START_NS
    if isinstance(value, _dt.datetime | str):
        try:
            stamp = (
                value
                if isinstance(value, _dt.datetime)
                else _dt.datetime.fromisoformat(value.replace("Z", "+00:00"))
            )
        except ValueError:
            return _fail(path, f"must be integer ns or an ISO time, got {value!r}")
        if stamp.tzinfo is None:
            stamp = stamp.replace(tzinfo=_dt.timezone.utc)
        return round(stamp.timestamp() * 1e6) * 1000
    return _number(value, path, ge=0, integer=True)


def parse_scenario(data: object, name: str = "scenario") -> Scenario:
    """Validate a scenario mapping (as read from YAML) into a ``Scenario``."""
    f = _Fields(data, "")
    scenario = Scenario(
        name=f.text("name", name),
        description=f.text("description", _d(Scenario, "description")),
        seed=f.number("seed", 0, ge=0, integer=True),
        start_ns=_start_ns(f.raw("start_ns"), "start_ns"),
        model=f.choice("model", "a", MODELS),
        track=_track(f.sub("track")),
        train=_train(f.sub("train")),
        motion=_motion(f.sub("motion")),
        irregularity=_irregularity(f.raw("irregularity"), "irregularity"),
        sensors=_sensors(f.sub("sensors")),
        counter=_counter(f.sub("counter")),
        rfid=_rfid(f.sub("rfid")),
        sim=_sim(f.sub("sim")),
        source=data,
    )
    f.close()
    return scenario


# --- the train of a scenario ------------------------------------------------------------


def build_vehicle(spec: VehicleSpec) -> Vehicle:
    """The catalogue vehicle of one scenario entry (loads t -> N, flat angles deg -> rad)."""
    from wim_model.vehicles import locomotive_bobo, locomotive_coco, passenger_coach, sgns, shimmns

    if spec.type in LOCOMOTIVES:
        make = locomotive_bobo if spec.type == "loco_bobo" else locomotive_coco
        return make(spec.vehicle_id)
    flats: list[WheelFlat | None] = [None] * 4
    for f in spec.flats:
        flats[f.axle] = WheelFlat(
            length_m=f.length_m, angle_rad=math.radians(f.angle_deg), side=f.side
        )
    share = spec.left_share or (0.5,)
    kw = {
        "vehicle_id": spec.vehicle_id,
        "left_share": share[0] if len(share) == 1 else share,
        "flats": tuple(flats) if spec.flats else (),
    }
    if spec.type == "passenger_coach":
        return passenger_coach(**kw)
    make = shimmns if spec.type == "shimmns" else sgns
    return make(spec.load or tuple(t * 1000.0 * G_MPS2 for t in spec.axle_loads_t), **kw)


def build_train(spec: TrainSpec) -> Train:
    """The scenario's train: the ``paper-8`` preset or its list of vehicles."""
    if spec.preset == "paper-8":
        return paper8_train()
    return Train(tuple(build_vehicle(v) for v in spec.vehicles))


# --- files, names and overrides ----------------------------------------------------------


def shipped_scenarios() -> tuple[str, ...]:
    """Names of the scenarios shipped in ``wim_sim/scenarios``."""
    folder = resources.files("wim_sim") / "scenarios"
    return tuple(sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".yaml")))


def _read_text(path_or_name: str | Path) -> tuple[str, str]:
    path = Path(path_or_name)
    if path.suffix in (".yaml", ".yml") or path.exists():
        if not path.is_file():
            raise ScenarioError("scenario", f"no such file: {path}")
        return path.read_text(encoding="utf-8"), path.stem
    name = str(path_or_name)
    if name not in shipped_scenarios():
        near = difflib.get_close_matches(name, shipped_scenarios(), n=3)
        hint = f"; did you mean {' or '.join(near)}?" if near else ""
        raise ScenarioError(
            "scenario",
            f"{name!r} is neither a file nor a shipped "
            f"scenario{hint} (shipped: "
            f"{', '.join(shipped_scenarios())})",
        )
    folder = resources.files("wim_sim") / "scenarios"
    return (folder / f"{name}.yaml").read_text(encoding="utf-8"), name


def apply_overrides(data: Mapping[str, Any], overrides: Mapping[str, object]) -> dict:
    """A deep copy of ``data`` with ``{"a.b.c": value}`` set (list items by index)."""
    out = yaml.safe_load(yaml.safe_dump(dict(data)))
    for dotted, value in overrides.items():
        keys = dotted.split(".")
        node: Any = out
        for depth, key in enumerate(keys):
            path = ".".join(keys[: depth + 1])
            last = depth == len(keys) - 1
            if isinstance(node, list):
                if not key.isdigit() or int(key) >= len(node):
                    _fail(path, f"is not an item of a list of {len(node)}")
                key = int(key)
            elif not isinstance(node, dict):
                _fail(path, f"cannot be set: {'.'.join(keys[:depth])} is not a mapping")
            if last:
                node[key] = value
            else:
                if isinstance(node, dict) and node.get(key) is None:
                    node[key] = {}
                node = node[key]
    return out


def parse_override(text: str) -> tuple[str, object]:
    """``"a.b=value"`` -> ("a.b", value parsed as a YAML scalar or list)."""
    path, sep, value = text.partition("=")
    if not sep or not path.strip():
        raise ScenarioError("--set", f"must be path=value, got {text!r}")
    try:
        return path.strip(), yaml.safe_load(value)
    except yaml.YAMLError as e:
        raise ScenarioError(path.strip(), f"value {value!r} is not YAML: {e}") from e


def load_scenario(
    path_or_name: str | Path, overrides: Mapping[str, object] | None = None
) -> Scenario:
    """Read, override and validate a scenario file or shipped scenario name.

    Parameters
    ----------
    path_or_name : a ``.yaml`` path, or a name from ``shipped_scenarios()``.
    overrides : ``{"dotted.path": value}`` applied before validation, e.g.
        ``{"motion.speed_mps": 15.0, "seed": 3}``.

    Raises
    ------
    ScenarioError : naming the field path and what is wrong.
    """
    text, stem = _read_text(path_or_name)
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise ScenarioError("scenario", f"is not valid YAML: {e}") from e
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ScenarioError("scenario", f"must be a mapping, got {_kind(data)}")
    return parse_scenario(apply_overrides(data, overrides or {}), name=stem)
