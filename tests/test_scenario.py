import pytest
import yaml

from wim_sim.errors import ScenarioError
from wim_sim.scenario import (
    DEFAULT_START_NS,
    load_scenario,
    parse_override,
    parse_scenario,
    shipped_scenarios,
)


def test_shipped_names_load_by_name():
    assert {"paper-8", "paper-8-ideal"} <= set(shipped_scenarios())
    s = load_scenario("paper-8")
    assert s.name == "paper-8"
    assert s.motion.speed_mps == 20.0
    lc = s.sensors.load_cell
    assert (lc.dynamics.bandwidth_hz, lc.dynamics.zeta, lc.range_n) == (20.0, 0.7, 100e3)
    assert (lc.noise, lc.noise_pct, lc.bias_pct, lc.sample_rate_hz) == ("uniform", 5.0, 0.2, 1e3)
    assert s.track.perturb == (0.05, 0.10)
    assert s.sensors.n_sleepers == 10 and s.train.preset == "paper-8"
    assert s.start_ns == DEFAULT_START_NS


def test_ideal_twin_differs_only_in_disturbances():
    real, ideal = load_scenario("paper-8"), load_scenario("paper-8-ideal")
    assert ideal.sensors.load_cell.dynamics.bandwidth_hz is None
    assert ideal.sensors.load_cell.noise_pct == 0 and ideal.sensors.load_cell.bias_pct == 0
    assert ideal.track.perturb is None
    for part in ("train", "motion", "model", "rfid", "seed"):
        assert getattr(ideal, part) == getattr(real, part)
    assert ideal.counter.heads_x_m == real.counter.heads_x_m


def test_overrides_set_nested_values():
    s = load_scenario(
        "paper-8", {"motion.speed_mps": 12.5, "seed": 9, "sensors.load_cell.bandwidth_hz": None}
    )
    assert s.motion.speed_mps == 12.5 and s.seed == 9
    assert s.sensors.load_cell.dynamics.bandwidth_hz is None
    assert yaml.safe_load(s.to_yaml())["motion"]["speed_mps"] == 12.5
    assert parse_override("train.vehicles=[]") == ("train.vehicles", [])


def test_yaml_copy_loads_back_equal(tmp_path):
    s = load_scenario("paper-8", {"sensors.layout": "two-rail"})
    path = tmp_path / "copy.yaml"
    path.write_text(s.to_yaml())
    assert load_scenario(path) == s


@pytest.mark.parametrize(
    ("overrides", "field", "reason"),
    [
        (
            {"sensors.load_cell.bandwidth_hz": -3},
            "sensors.load_cell.bandwidth_hz",
            "must be > 0 or null, got -3",
        ),
        ({"motion.speed_mps": "fast"}, "motion.speed_mps", "must be a finite number"),
        ({"model": "f"}, "model", "must be one of a, b, c, d, e"),
        ({"track.perturb": [0.1, 0.05]}, "track.perturb.1", "must be >= 0.1"),
        ({"sensors.n_sleepers": 2.5}, "sensors.n_sleepers", "must be an integer"),
        (
            {"sensors.load_cell.bits": 12, "sensors.load_cell.step": 5.0},
            "sensors.load_cell.bits",
            "not both",
        ),
        ({"counter.heads": {"entry": "x"}}, "counter.heads.entry", "finite number"),
        (
            {"train.preset": None, "train.vehicles": [{"type": "tram"}]},
            "train.vehicles.0.type",
            "must be one of shimmns, sgns, passenger_coach, loco_bobo, loco_coco",
        ),
        (
            {"train.preset": None,
             "train.vehicles": [{"type": "loco_coco", "flats": [{"axle": 0, "length_m": 0.05}]}]},
            "train.vehicles.0.flats",
            "not loco_coco",
        ),
        (
            {
                "train.preset": None,
                "train.vehicles": [{"type": "shimmns", "flats": [{"axle": 0, "length_m": -1}]}],
            },
            "train.vehicles.0.flats.0.length_m",
            "must be > 0",
        ),
        (
            {
                "train.preset": None,
                "train.vehicles": [{"type": "passenger_coach", "load": "empty"}],
            },
            "train.vehicles.0.load",
            "freight wagons ('shimmns', 'sgns') only",
        ),
        ({"sim.dt_s": 0}, "sim.dt_s", "must be > 0"),
        ({"start_ns": "yesterday"}, "start_ns", "ISO time"),
        ({"motion": 5}, "motion", "must be a mapping"),
        ({"irregularity": {"psd": "ore"}}, "irregularity.psd", "must be one of"),
        (
            {
                "train.preset": None,
                "train.vehicles": [{"type": "shimmns", "axle_loads_t": [1, 1, 1, 1]}],
            },
            "train.vehicles.0",
            "too small to carry",
        ),
        (
            {"sensors.strain_gauges": [{"x_m": 1.0, "kind": "torsion"}]},
            "sensors.strain_gauges.0.kind",
            "must be one of bending_strain, shear_strain",
        ),
    ],
)
def test_errors_name_the_field_path(overrides, field, reason):
    with pytest.raises(ScenarioError) as e:
        load_scenario("paper-8", overrides)
    assert e.value.field == field
    assert reason in e.value.reason


def test_unknown_key_is_rejected_with_a_suggestion():
    with pytest.raises(ScenarioError) as e:
        load_scenario("paper-8", {"sensors.load_cell.bandwith_hz": 30})
    assert e.value.field == "sensors.load_cell.bandwith_hz"
    assert "did you mean bandwidth_hz" in e.value.reason
    with pytest.raises(ScenarioError, match=r"^spped: unknown key"):
        parse_scenario({"spped": 1})


def test_unknown_name_and_missing_file():
    with pytest.raises(ScenarioError, match="did you mean paper-8"):
        load_scenario("paper8")
    with pytest.raises(ScenarioError, match="no such file"):
        load_scenario("/nonexistent/x.yaml")


def test_vehicle_list_and_iso_start():
    s = parse_scenario(
        {
            "start_ns": "2026-03-01T12:00:00Z",
            "train": {
                "vehicles": [
                    {"type": "shimmns", "load": "empty", "id": "31 80 4675 001-2"},
                    {
                        "type": "shimmns",
                        "axle_loads_t": [20, 20, 18, 18],
                        "left_share": [0.5, 0.55, 0.5, 0.5],
                        "flats": [{"axle": 1, "side": "right", "length_m": 0.05, "angle_deg": 90}],
                    },
                    {"type": "passenger_coach"},
                ]
            },
        }
    )
    v = s.train.vehicles
    assert s.train.preset is None and len(v) == 3
    assert v[0].vehicle_id == "31 80 4675 001-2" and v[0].load == "empty"
    assert v[1].axle_loads_t == (20.0, 20.0, 18.0, 18.0) and v[1].load is None
    assert v[1].flats[0].side == "right" and v[1].flats[0].length_m == 0.05
    assert v[2].vehicle_id == "passenger_coach-2"
    assert s.start_ns == DEFAULT_START_NS + (31 + 28) * 86400 * 10**9 + 12 * 3600 * 10**9


def test_vehicle_list_builds_the_catalogue_train():
    from wim_sim.scenario import build_train

    s = parse_scenario(
        {
            "train": {
                "vehicles": [
                    {
                        "type": "shimmns",
                        "axle_loads_t": [20, 20, 18, 18],
                        "left_share": 0.55,
                        "flats": [{"axle": 2, "side": "right", "length_m": 0.05, "angle_deg": 90}],
                    },
                    {"type": "passenger_coach", "id": "coach-1"},
                ]
            }
        }
    )
    train = build_train(s.train)
    w, c = train.vehicles
    assert [q / 9.80665e3 for q in w.axle_loads_n] == pytest.approx([20, 20, 18, 18])
    assert w.left_share == (0.55,) * 4
    assert w.flats[2].side == "right" and w.flats[2].angle_rad == pytest.approx(3.14159265 / 2)
    assert [f is None for f in w.flats] == [True, True, False, True]
    assert c.vehicle_id == "coach-1" and c.vehicle_type == "passenger_coach"
    assert train.n_axles == 8


def test_a_locomotive_leads_a_scenario_s_train():
    """A locomotive of the catalogue (the known reference load the dynamic weighing
    learns from): its type, its axles and its catalogue mass."""
    from wim_sim.scenario import build_train

    s = parse_scenario({"train": {"vehicles": [{"type": "loco_coco", "id": "L1"},
                                               {"type": "shimmns"}]}})
    loco, wagon = build_train(s.train).vehicles
    assert (loco.vehicle_id, loco.vehicle_type, loco.n_axles) == ("L1", "loco_coco", 6)
    assert sum(loco.axle_loads_n) / 9.80665 == pytest.approx(126_000.0)
    assert wagon.vehicle_type == "shimmns"


def test_an_sgns_wagon_is_the_catalogue_s_in_every_load_state():
    """The field bench's second freight family through a scenario: an Sgns empty, part
    loaded, loaded (its catalogue masses: 19.5, 54.75, 90 t) or on 4 axle loads, each
    on the catalogue's Sgns geometry (19.64 m over buffers)."""
    from wim_model.vehicles import SGNS_GROSS_KG, SGNS_TARE_KG
    from wim_sim.scenario import build_train

    s = parse_scenario({"train": {"vehicles": [
        {"type": "sgns", "load": "empty"}, {"type": "sgns", "load": "part"},
        {"type": "sgns"}, {"type": "sgns", "axle_loads_t": [10, 10, 12, 12]}]}})
    train = build_train(s.train)
    masses_t = [sum(v.axle_loads_n) / 9.80665e3 for v in train.vehicles]
    tare, gross = SGNS_TARE_KG / 1e3, SGNS_GROSS_KG / 1e3
    assert masses_t == pytest.approx([tare, 0.5 * (tare + gross), gross, 44.0])
    assert {(v.vehicle_type, v.length_m) for v in train.vehicles} == {("sgns", 19.64)}
    with pytest.raises(ScenarioError, match=r"train\.vehicles\.0\.load"):
        parse_scenario({"train": {"vehicles": [{"type": "sgns", "load": "half"}]}})


def test_an_empty_scenario_is_every_dataclass_default():
    """The defaults are written once, in the spec dataclasses: the parser reads them there."""
    from wim_sim import scenario as sc

    s = sc.parse_scenario({})
    assert (s.track, s.train, s.motion, s.sensors, s.counter, s.rfid, s.sim) == (
        sc.TrackSpec(), sc.TrainSpec(), sc.MotionSpec(), sc.SensorsSpec(), sc.CounterSpec(),
        sc.RfidSpec(), sc.SimSpec())
    assert s.description == ""


def test_traffic_draws_sgns_wagons_when_asked_and_keeps_its_default_plans():
    """`wim_sim.traffic` draws an Sgns's load as a Shimmns's (a state or 4 random axle
    loads), each a scenario that builds; the default types are the four of before, so a
    seed's default plan is the one it was."""
    from wim_sim.scenario import build_train
    from wim_sim.traffic import DEFAULT_VEHICLE_TYPES, TrafficSpec, plan_traffic

    plans = plan_traffic(TrafficSpec(n_trains=12, seed=3, vehicle_types=("sgns",)))
    vehicles = [v for p in plans for v in p.overrides["train"]["vehicles"]]
    assert {v["type"] for v in vehicles} == {"sgns"}
    assert {"load" in v for v in vehicles} == {True, False}  # states and axle loads
    for p in plans:
        train = build_train(parse_scenario({"train": p.overrides["train"]}).train)
        assert {v.vehicle_type for v in train.vehicles} == {"sgns"}
    assert TrafficSpec().vehicle_types == DEFAULT_VEHICLE_TYPES
    assert "sgns" not in DEFAULT_VEHICLE_TYPES
