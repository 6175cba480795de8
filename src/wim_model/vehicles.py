"""Vehicles and trains: static axle loads, the dynamic parameters of the seed's five
vehicle models (seed section 3, Figures 9-10), wheel flats, and the catalogue.

Conventions
    Axle and bogie positions are OFFSETS from the vehicle's front buffer (m, growing
    towards the rear); a train adds the lengths over buffers of the vehicles in front.
    Loads are static forces (N) of a whole axle (both rails); ``left_share`` is the
    fraction on the left wheel. A planar model simulates ONE rail: every wheel load is
    the axle load times that rail's share, and the masses, inertias and suspension
    elements of the half vehicle on that rail are used (see `Vehicle`).

Wheel flat geometry (rounded flat)
    A flat of length L on a wheel of radius R has depth d = L^2 / (16 R) (Wu and
    Thompson, J. Sound Vib. 251, 2002). Its radius defect at rolling arc position s from
    the flat centre is

        dr(s) = d/2 * (1 + cos(2 pi s / L))   for |s| < L/2,   0 elsewhere,

    (i.e. d/2 (1 - cos(2 pi s'/L)) with s' = s + L/2 measured from the flat's leading
    edge), repeating every 2 pi R of rolling. The wheel centre sits dr lower than on a
    round wheel, which is how the flat enters the contact of the models that have wheel
    DOFs (b-e).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from wim_msgs_py.errors import RecordError
from wim_msgs_py.records import G_MPS2, RAILS


def _positive(path: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise RecordError(path, f"must be a finite number > 0, got {value!r}")


def _nonneg(path: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
        raise RecordError(path, f"must be a finite number >= 0, got {value!r}")


@dataclass(frozen=True)
class WheelFlat:
    """A flat on one wheel of an axle.

    Attributes
    ----------
    length_m : flat length L (m).
    angle_rad : angular position of the flat centre at t = 0, measured from the contact
        point in the direction of rolling: the centre reaches the rail after the wheel has
        rolled ``R * angle_rad`` (0 = on the rail at t = 0).
    side : ``left`` or ``right`` wheel of the axle.
    """

    length_m: float
    angle_rad: float = 0.0
    side: str = "left"

    def __post_init__(self) -> None:
        _positive("flat.length_m", self.length_m)
        if not math.isfinite(self.angle_rad):
            raise RecordError("flat.angle_rad", f"must be finite, got {self.angle_rad!r}")
        if self.side not in RAILS:
            raise RecordError("flat.side", f"must be one of {RAILS}, got {self.side!r}")

    def depth_m(self, radius_m: float) -> float:
        """Depth d = L^2 / (16 R) (m) on a wheel of radius ``radius_m``."""
        return self.length_m**2 / (16.0 * radius_m)

    def offset_m(self, rolled_m: np.ndarray, radius_m: float) -> np.ndarray:
        """Arc s (m) from the flat centre to the contact after rolling ``rolled_m`` (any
        shape, m) since t = 0, wrapped to [-pi R, pi R)."""
        if self.length_m >= 2.0 * math.pi * radius_m:
            raise RecordError("flat.length_m", "must be shorter than the wheel circumference")
        circ = 2.0 * math.pi * radius_m
        s = np.asarray(rolled_m, dtype=float) - radius_m * self.angle_rad
        return (s + 0.5 * circ) % circ - 0.5 * circ

    def drop_m(self, rolled_m: np.ndarray, radius_m: float) -> np.ndarray:
        """Radius defect dr (m) at the contact after rolling ``rolled_m`` (any shape, m)
        since t = 0 (the module docstring's formula)."""
        s = self.offset_m(rolled_m, radius_m)
        half = 0.5 * self.length_m
        shape = 0.5 * (1.0 + np.cos(math.pi * s / half))
        return np.where(np.abs(s) < half, self.depth_m(radius_m) * shape, 0.0)


@dataclass(frozen=True)
class Vehicle:
    """One vehicle: geometry, static loads and the dynamic parameters of models (a)-(e).

    Attributes
    ----------
    vehicle_id, vehicle_type : identity (as the RFID tag reports it).
    length_m : length over buffers (m).
    axle_offsets_m : (n_axles,) axle positions from the front buffer (m).
    axle_loads_n : (n_axles,) static axle loads, both rails (N).
    left_share : (n_axles,) fraction of each axle load on the left wheel (0.5 balanced).
    wheel_radius_m : nominal wheel radius R (m).
    unsprung_mass_kg : one wheelset with its axle boxes (kg); half of it per rail.
    primary_k_n_per_m, primary_c_ns_per_m : primary suspension of ONE axle box (one wheel).
    body_pitch_inertia_kgm2 : car body pitch inertia about its centre of gravity (kg m^2),
        whole body at these loads; the body MASS is not a parameter: it is what the axle
        loads leave after the wheelsets and bogie frames (`body_mass_kg`), so the static
        loads are met exactly.
    bogie_mass_kg, bogie_pitch_inertia_kgm2 : one bogie frame (sprung part of the bogie,
        without the wheelsets), kg and kg m^2.
    bogie_centre_offsets_m : (2,) bogie centres from the front buffer (m).
    bogie_wheelbase_m : axle distance within a bogie (m).
    secondary_k_n_per_m, secondary_c_ns_per_m : secondary suspension of ONE bogie on ONE
        side (N/m, N s/m).
    contact_k_n_per_m : linearised Hertz contact stiffness of one wheel (N/m).
    flats : (n_axles,) a `WheelFlat` or None per axle.
    """

    vehicle_id: str
    vehicle_type: str
    length_m: float
    axle_offsets_m: tuple[float, ...]
    axle_loads_n: tuple[float, ...]
    left_share: tuple[float, ...]
    wheel_radius_m: float
    unsprung_mass_kg: float
    primary_k_n_per_m: float
    primary_c_ns_per_m: float
    body_pitch_inertia_kgm2: float
    bogie_mass_kg: float
    bogie_pitch_inertia_kgm2: float
    bogie_centre_offsets_m: tuple[float, float]
    bogie_wheelbase_m: float
    secondary_k_n_per_m: float
    secondary_c_ns_per_m: float
    contact_k_n_per_m: float = 1.2e9
    flats: tuple[WheelFlat | None, ...] = ()

    def __post_init__(self) -> None:
        p = f"vehicle[{self.vehicle_id}]"
        n = len(self.axle_offsets_m)
        if n == 0:
            raise RecordError(f"{p}.axle_offsets_m", "needs at least one axle")
        for name in ("axle_loads_n", "left_share"):
            if len(getattr(self, name)) != n:
                raise RecordError(f"{p}.{name}", f"needs {n} values (one per axle)")
        if self.flats and len(self.flats) != n:
            raise RecordError(f"{p}.flats", f"needs {n} entries (WheelFlat or None per axle)")
        _positive(f"{p}.length_m", self.length_m)
        for i, o in enumerate(self.axle_offsets_m):
            if not (isinstance(o, (int, float)) and 0 <= o <= self.length_m):
                raise RecordError(f"{p}.axle_offsets_m.{i}",
                                  f"must lie within the vehicle [0, {self.length_m}], got {o!r}")
        if list(self.axle_offsets_m) != sorted(self.axle_offsets_m):
            raise RecordError(f"{p}.axle_offsets_m", "must increase from the front")
        for i, q in enumerate(self.axle_loads_n):
            _positive(f"{p}.axle_loads_n.{i}", q)
        for i, s in enumerate(self.left_share):
            if not (isinstance(s, (int, float)) and 0.0 <= s <= 1.0):
                raise RecordError(f"{p}.left_share.{i}", f"must be in [0, 1], got {s!r}")
        for name in ("wheel_radius_m", "unsprung_mass_kg", "primary_k_n_per_m",
                     "body_pitch_inertia_kgm2", "bogie_mass_kg", "bogie_pitch_inertia_kgm2",
                     "bogie_wheelbase_m", "secondary_k_n_per_m", "contact_k_n_per_m"):
            _positive(f"{p}.{name}", getattr(self, name))
        for name in ("primary_c_ns_per_m", "secondary_c_ns_per_m"):
            _nonneg(f"{p}.{name}", getattr(self, name))
        if len(self.bogie_centre_offsets_m) != 2:
            raise RecordError(f"{p}.bogie_centre_offsets_m", "needs 2 bogie centres")
        if self.body_mass_kg <= 0:
            raise RecordError(f"{p}.axle_loads_n", "too small to carry the wheelsets and "
                              f"bogie frames (body mass {self.body_mass_kg:.0f} kg)")

    @property
    def n_axles(self) -> int:
        """Number of axles."""
        return len(self.axle_offsets_m)

    @property
    def mass_kg(self) -> float:
        """Total vehicle mass from the static axle loads (kg)."""
        return sum(self.axle_loads_n) / G_MPS2

    @property
    def body_mass_kg(self) -> float:
        """Car body (with payload): total mass minus wheelsets and bogie frames (kg)."""
        return self.mass_kg - self.n_axles * self.unsprung_mass_kg - 2 * self.bogie_mass_kg

    def wheel_loads_n(self, side: str) -> np.ndarray:
        """(n_axles,) static wheel loads on rail ``side`` (N)."""
        share = np.asarray(self.left_share, dtype=float)
        if side == "right":
            share = 1.0 - share
        elif side != "left":
            raise RecordError("side", f"must be one of {RAILS}, got {side!r}")
        return np.asarray(self.axle_loads_n, dtype=float) * share

    def bogie_of_axle(self) -> np.ndarray:
        """(n_axles,) 0 or 1: the bogie (nearest centre) each axle belongs to."""
        o = np.asarray(self.axle_offsets_m, dtype=float)
        c = np.asarray(self.bogie_centre_offsets_m, dtype=float)
        return np.argmin(np.abs(o[:, None] - c[None, :]), axis=1)

    def flat_of_axle(self, axle: int, side: str) -> WheelFlat | None:
        """The flat on the ``side`` wheel of ``axle``, or None."""
        if not self.flats:
            return None
        f = self.flats[axle]
        return f if f is not None and f.side == side else None


@dataclass(frozen=True)
class Train:
    """Vehicles coupled in order from the front of the train."""

    vehicles: tuple[Vehicle, ...]

    def __post_init__(self) -> None:
        if len(self.vehicles) == 0:
            raise RecordError("train.vehicles", "needs at least one vehicle")
        ids = [v.vehicle_id for v in self.vehicles]
        if len(set(ids)) != len(ids):
            raise RecordError("train.vehicles", f"vehicle ids must be unique, got {ids}")

    @property
    def vehicle_front_offsets_m(self) -> np.ndarray:
        """(n_vehicles,) front buffer of each vehicle from the train front (m)."""
        lengths = np.array([v.length_m for v in self.vehicles])
        return np.concatenate([[0.0], np.cumsum(lengths)[:-1]])

    @property
    def length_m(self) -> float:
        """Train length over buffers (m)."""
        return float(sum(v.length_m for v in self.vehicles))

    @property
    def axle_offsets_m(self) -> np.ndarray:
        """(n_axles,) every axle from the train's front buffer (m)."""
        return np.concatenate([f + np.asarray(v.axle_offsets_m) for f, v in
                               zip(self.vehicle_front_offsets_m, self.vehicles, strict=True)])

    @property
    def n_axles(self) -> int:
        """Number of axles of the train."""
        return sum(v.n_axles for v in self.vehicles)

    @property
    def static_axle_loads_n(self) -> np.ndarray:
        """(n_axles,) static axle loads, both rails (N)."""
        return np.concatenate([np.asarray(v.axle_loads_n, dtype=float) for v in self.vehicles])

    def static_wheel_loads_n(self, side: str) -> np.ndarray:
        """(n_axles,) static wheel loads on rail ``side`` (N)."""
        return np.concatenate([v.wheel_loads_n(side) for v in self.vehicles])

    @property
    def vehicle_index(self) -> np.ndarray:
        """(n_axles,) index of the vehicle of every axle."""
        return np.concatenate([np.full(v.n_axles, i) for i, v in enumerate(self.vehicles)])

    @property
    def bogie_index(self) -> np.ndarray:
        """(n_axles,) train-wide bogie index of every axle (2 per vehicle, from the front)."""
        return np.concatenate([2 * i + v.bogie_of_axle() for i, v in enumerate(self.vehicles)])


# --- catalogue ---------------------------------------------------------------------------

# Shimmns-type coil wagon on Y25 bogies. Published figures: 12.04 m over buffers,
# bogie wheelbase 1.80 m, wheels 920 mm, complete bogie ~4.75 t, tare 22-23 t (22.5 t
# used), gross <= 90 t, bogie centres 7.00 m (not published; our choice).
# Our assumptions (typical of freight stock, not a data sheet): wheelset with axle boxes
# 1.40 t, so a bogie frame with bolster is 4.75 - 2 x 1.40 = 1.95 t, pitch radius of
# gyration 0.75 m; Y25 bi-flex primary springs per axle box 0.6 MN/m (tare, outer coils)
# and 1.5 MN/m (loaded, inner coils engaged; used when the mean axle load >= 12 t), the
# Lenoir friction damper linearised as 15 kN s/m per box; no secondary springs on a Y25
# (centre pivot and side bearers): modelled as a stiff 200 MN/m, 200 kN s/m per bogie and
# side; car body pitch radius of gyration L/sqrt(12) of a 10.8 m body; Hertz 1.2e9 N/m.
SHIMMNS_TARE_KG = 22_500.0
SHIMMNS_GROSS_KG = 90_000.0


def _body_inertia(loads_n: Sequence[float], n_axles: int, wheelset_kg: float,
                  frame_kg: float, body_length_m: float) -> float:
    body_kg = sum(loads_n) / G_MPS2 - n_axles * wheelset_kg - 2 * frame_kg
    return max(body_kg, 1.0) * body_length_m**2 / 12.0


def _y25_wagon(vehicle_type: str, length_m: float, bogie_centres_m: tuple[float, float],
               body_length_m: float, masses_kg: dict[str, float],
               load: str | Sequence[float], vehicle_id: str,
               left_share: float | Sequence[float],
               flats: tuple[WheelFlat | None, ...]) -> Vehicle:
    """A 4-axle wagon on two Y25 bogies (the Shimmns comment's values) with its geometry
    and named load states (``masses_kg``: state -> gross mass) or 4 axle loads (N)."""
    if isinstance(load, str):
        if load not in masses_kg:
            raise RecordError(f"{vehicle_type}.load", f"must be one of {sorted(masses_kg)} "
                              f"or 4 axle loads, got {load!r}")
        loads = (masses_kg[load] * G_MPS2 / 4.0,) * 4
    else:
        loads = tuple(float(q) for q in load)
        if len(loads) != 4:
            raise RecordError(f"{vehicle_type}.load", f"needs 4 axle loads, got {len(loads)}")
    shares = ((float(left_share),) * 4 if isinstance(left_share, (int, float))
              else tuple(float(s) for s in left_share))
    wheelset, frame, half = 1400.0, 1950.0, 0.90  # half the 1.80 m wheelbase
    loaded = sum(loads) / 4.0 >= 12_000.0 * G_MPS2
    axles = tuple(round(c + d, 6) for c in bogie_centres_m for d in (-half, half))
    return Vehicle(
        vehicle_id=vehicle_id, vehicle_type=vehicle_type, length_m=length_m,
        axle_offsets_m=axles, axle_loads_n=loads, left_share=shares,
        wheel_radius_m=0.46, unsprung_mass_kg=wheelset,
        primary_k_n_per_m=1.5e6 if loaded else 0.6e6, primary_c_ns_per_m=15e3,
        body_pitch_inertia_kgm2=_body_inertia(loads, 4, wheelset, frame, body_length_m),
        bogie_mass_kg=frame, bogie_pitch_inertia_kgm2=frame * 0.75**2,
        bogie_centre_offsets_m=bogie_centres_m, bogie_wheelbase_m=2 * half,
        secondary_k_n_per_m=200e6, secondary_c_ns_per_m=200e3,
        contact_k_n_per_m=1.2e9, flats=flats,
    )


def shimmns(load: str | Sequence[float] = "loaded", vehicle_id: str = "shimmns",
            left_share: float | Sequence[float] = 0.5,
            flats: tuple[WheelFlat | None, ...] = ()) -> Vehicle:
    """A Shimmns-type wagon on Y25 bogies (values and sources: the comment above).

    Parameters
    ----------
    load : ``empty`` (tare 22.5 t), ``part`` (56.25 t, half the payload), ``loaded``
        (gross 90 t), or the 4 static axle loads in N one by one (off-centre loads:
        unequal axles, also within a bogie).
    vehicle_id : the RFID identity.
    left_share : fraction of each axle load on the left wheel (one value or 4).
    flats : per axle a `WheelFlat` or None (empty = no flats).
    """
    masses = {"empty": SHIMMNS_TARE_KG, "loaded": SHIMMNS_GROSS_KG,
              "part": 0.5 * (SHIMMNS_TARE_KG + SHIMMNS_GROSS_KG)}
    return _y25_wagon("shimmns", 12.04, (2.52, 9.52), 10.8, masses, load, vehicle_id,
                      left_share, flats)


# Sgns-type container flat wagon on Y25 bogies (the second freight family; typical of
# the type, not one data sheet): 19.64 m over buffers, bogie centres 14.20 m, tare
# 19.5 t, gross 90 t; the Y25 values of the Shimmns comment; a flat frame's pitch radius
# of gyration L/sqrt(12) of its 18.4 m length (a container load spread along it).
SGNS_TARE_KG = 19_500.0
SGNS_GROSS_KG = 90_000.0


def sgns(load: str | Sequence[float] = "loaded", vehicle_id: str = "sgns",
         left_share: float | Sequence[float] = 0.5,
         flats: tuple[WheelFlat | None, ...] = ()) -> Vehicle:
    """An Sgns-type container wagon on Y25 bogies (values: the comment above); ``load``
    ``empty`` (19.5 t), ``part`` (54.75 t), ``loaded`` (90 t) or 4 axle loads (N)."""
    masses = {"empty": SGNS_TARE_KG, "loaded": SGNS_GROSS_KG,
              "part": 0.5 * (SGNS_TARE_KG + SGNS_GROSS_KG)}
    s = 0.5 * (19.64 - 14.20)
    return _y25_wagon("sgns", 19.64, (s, 19.64 - s), 18.4, masses, load, vehicle_id,
                      left_share, flats)


# Locomotives (the mixed traffic's known reference loads).
# Bo'Bo' electric, geometry and mass as published for the Siemens ES64U2 ("Taurus"):
# 19.28 m over buffers, bogie pivots 9.90 m apart, bogie wheelbase 3.00 m, wheels
# 1150 mm, 86 t on 4 equal axles. Our assumptions (typical of modern locomotives with
# frame-mounted motors, not a data sheet): wheelset with axle boxes and hollow shaft
# 2.2 t, bogie frame with motors and gears 8.5 t (pitch radius of gyration 1.0 m),
# primary 1.1 MN/m and 20 kN s/m per axle box, flexicoil secondary 0.9 MN/m and 35 kN s/m
# per bogie and side (body bounce ~1.2 Hz, damping ~15 % of critical), body pitch
# radius of gyration L/sqrt(12) of an 18.5 m body.
# Co'Co' diesel, geometry and mass as published for the British Rail class 66 (EMD
# JT42CWR): 21.35 m over buffers, 126 t on 6 equal axles, wheels 1067 mm; bogie centres
# 13.30 m and axle spacing 2 x 2.00 m are our reading of its general arrangement, not a
# data sheet. Assumed: nose-suspended motors put 3.4 t on each wheelset, bogie frame with
# the motors' other halves 9.0 t (pitch radius of gyration 1.2 m), primary 1.6 MN/m and
# 25 kN s/m per axle box, secondary 1.3 MN/m and 40 kN s/m per bogie and side, body pitch
# radius of gyration L/sqrt(12) of a 20.5 m body.


def _locomotive(vehicle_type: str, vehicle_id: str, mass_kg: float, length_m: float,
                axle_offsets_m: tuple[float, ...], bogie_centres_m: tuple[float, float],
                wheelbase_m: float, wheel_radius_m: float, wheelset_kg: float,
                frame_kg: float, frame_gyration_m: float, primary: tuple[float, float],
                secondary: tuple[float, float], body_length_m: float) -> Vehicle:
    n = len(axle_offsets_m)
    loads = (mass_kg * G_MPS2 / n,) * n
    return Vehicle(
        vehicle_id=vehicle_id, vehicle_type=vehicle_type, length_m=length_m,
        axle_offsets_m=axle_offsets_m, axle_loads_n=loads, left_share=(0.5,) * n,
        wheel_radius_m=wheel_radius_m, unsprung_mass_kg=wheelset_kg,
        primary_k_n_per_m=primary[0], primary_c_ns_per_m=primary[1],
        body_pitch_inertia_kgm2=_body_inertia(loads, n, wheelset_kg, frame_kg, body_length_m),
        bogie_mass_kg=frame_kg, bogie_pitch_inertia_kgm2=frame_kg * frame_gyration_m**2,
        bogie_centre_offsets_m=bogie_centres_m, bogie_wheelbase_m=wheelbase_m,
        secondary_k_n_per_m=secondary[0], secondary_c_ns_per_m=secondary[1],
    )


def locomotive_bobo(vehicle_id: str = "bobo") -> Vehicle:
    """A 4-axle Bo'Bo' electric locomotive, 86 t (values: the comment above)."""
    c0, c1 = 0.5 * (19.28 - 9.90), 0.5 * (19.28 + 9.90)
    return _locomotive("loco_bobo", vehicle_id, 86_000.0, 19.28,
                       (c0 - 1.5, c0 + 1.5, c1 - 1.5, c1 + 1.5), (c0, c1), 3.00, 0.575,
                       2200.0, 8500.0, 1.0, (1.1e6, 20e3), (0.9e6, 35e3), 18.5)


def locomotive_coco(vehicle_id: str = "coco") -> Vehicle:
    """A 6-axle Co'Co' diesel locomotive, 126 t (values: the comment above); the
    ``bogie_wheelbase_m`` is first to last axle of a bogie (4.00 m)."""
    c0, c1 = 0.5 * (21.35 - 13.30), 0.5 * (21.35 + 13.30)
    axles = tuple(round(c + d, 6) for c in (c0, c1) for d in (-2.0, 0.0, 2.0))
    return _locomotive("loco_coco", vehicle_id, 126_000.0, 21.35, axles, (c0, c1), 4.00,
                       0.5335, 3400.0, 9000.0, 1.2, (1.6e6, 25e3), (1.3e6, 40e3), 20.5)


# Passenger coach (UIC-Z1-like, typical values of the literature, not one data sheet):
# 26.4 m over buffers, bogie centres 19.0 m apart, wheelbase 2.5 m, wheels 890 mm, tare
# 42 t on 4 equal axles, wheelset 1.5 t, bogie frame 2.6 t (pitch radius of gyration
# 0.8 m), primary 0.9 MN/m and 8 kN s/m per axle box, secondary (air/coil) 0.35 MN/m and
# 20 kN s/m per bogie and side, body pitch radius of gyration L/sqrt(12) of a 26.1 m body.
def passenger_coach(vehicle_id: str = "coach", left_share: float | Sequence[float] = 0.5,
                    flats: tuple[WheelFlat | None, ...] = ()) -> Vehicle:
    """A passenger coach (values: the comment above), tare 42 t."""
    loads = (42_000.0 * G_MPS2 / 4.0,) * 4
    shares = ((float(left_share),) * 4 if isinstance(left_share, (int, float))
              else tuple(float(s) for s in left_share))
    wheelset, frame = 1500.0, 2600.0
    return Vehicle(
        vehicle_id=vehicle_id, vehicle_type="passenger_coach", length_m=26.4,
        axle_offsets_m=(2.45, 4.95, 21.45, 23.95), axle_loads_n=loads, left_share=shares,
        wheel_radius_m=0.445, unsprung_mass_kg=wheelset,
        primary_k_n_per_m=0.9e6, primary_c_ns_per_m=8e3,
        body_pitch_inertia_kgm2=_body_inertia(loads, 4, wheelset, frame, 26.1),
        bogie_mass_kg=frame, bogie_pitch_inertia_kgm2=frame * 0.8**2,
        bogie_centre_offsets_m=(3.7, 22.7), bogie_wheelbase_m=2.5,
        secondary_k_n_per_m=0.35e6, secondary_c_ns_per_m=20e3,
        contact_k_n_per_m=1.2e9, flats=flats,
    )


# The catalogue by RFID vehicle type: what a site knows of a vehicle it reads (its
# suspension; loads are estimated). A locomotive's mass is fixed: a reference load.
CATALOGUE: dict[str, Callable[[], Vehicle]] = {
    "shimmns": shimmns, "sgns": sgns, "passenger_coach": passenger_coach,
    "loco_bobo": locomotive_bobo, "loco_coco": locomotive_coco,
}
REFERENCE_TYPES = ("loco_bobo", "loco_coco")


def catalogue_vehicle(vehicle_type: str) -> Vehicle | None:
    """The catalogue's vehicle of ``vehicle_type`` (None when unknown)."""
    make = CATALOGUE.get(vehicle_type)
    return make() if make is not None else None


def at_loads(veh: Vehicle, axle_loads_n: Sequence[float]) -> Vehicle:
    """``veh``'s type at other static axle loads (N, one per axle): a Y25 wagon (Shimmns,
    Sgns) is built again, its primary springs' load state and its body's pitch inertia
    following the load; any other vehicle keeps its suspension, its loads replaced.

    Example
    -------
    >>> empty = at_loads(shimmns("loaded"), [22_500.0 * G_MPS2 / 4.0] * 4)
    >>> empty.primary_k_n_per_m == shimmns("empty").primary_k_n_per_m
    True
    """
    loads = tuple(float(q) for q in axle_loads_n)
    if veh.vehicle_type in ("shimmns", "sgns") and len(loads) == 4:
        return CATALOGUE[veh.vehicle_type](loads, vehicle_id=veh.vehicle_id,
                                           left_share=veh.left_share, flats=veh.flats)
    return replace(veh, axle_loads_n=loads)


PAPER8_AXLE_LOADS_T = ((22.0, 22.0, 21.0, 21.0), (9.5, 13.0, 16.5, 17.0))


def paper8_train() -> Train:
    """The benchmark train ``paper-8`` (docs/estimator.md): two Shimmns wagons, static axle
    loads (t) 22, 22, 21, 21 | 9.5, 13, 16.5, 17 (wagon 2 off-centre), balanced rails."""
    return Train(tuple(
        shimmns(tuple(t * 1000.0 * G_MPS2 for t in loads), vehicle_id=f"wagon-{i + 1}")
        for i, loads in enumerate(PAPER8_AXLE_LOADS_T)))


__all__ = [
    "CATALOGUE",
    "PAPER8_AXLE_LOADS_T",
    "REFERENCE_TYPES",
    "Train",
    "Vehicle",
    "WheelFlat",
    "at_loads",
    "catalogue_vehicle",
    "locomotive_bobo",
    "locomotive_coco",
    "paper8_train",
    "passenger_coach",
    "sgns",
    "shimmns",
]
