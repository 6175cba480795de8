-- The projections of the journal, the same in both dialects (migration 0002 of each).
CREATE TABLE passages (
    passage_id TEXT PRIMARY KEY,
    site_id TEXT NOT NULL,
    seq BIGINT NOT NULL,
    start_ns BIGINT NOT NULL,
    end_ns BIGINT NOT NULL,
    speed_mps DOUBLE PRECISION,
    train_mass_kg DOUBLE PRECISION,
    n_axles INTEGER NOT NULL,
    n_vehicles INTEGER NOT NULL,
    status TEXT NOT NULL,
    reason TEXT NOT NULL,
    mode TEXT NOT NULL,
    decoded TEXT NOT NULL                   -- 'strict' (schema checked) or 'tolerant'
);
CREATE INDEX passages_site_time ON passages (site_id, start_ns);
CREATE INDEX passages_time ON passages (start_ns);
CREATE TABLE axles (
    passage_id TEXT NOT NULL,
    axle_index INTEGER NOT NULL,
    site_id TEXT NOT NULL,
    seq BIGINT NOT NULL,
    vehicle_index INTEGER NOT NULL,
    vehicle_id TEXT NOT NULL,
    load_n DOUBLE PRECISION,
    std_n DOUBLE PRECISION,
    left_n DOUBLE PRECISION,
    right_n DOUBLE PRECISION,
    speed_mps DOUBLE PRECISION,
    stamp_ns BIGINT NOT NULL,
    PRIMARY KEY (passage_id, axle_index)
);
CREATE INDEX axles_vehicle ON axles (vehicle_id, stamp_ns);
CREATE TABLE vehicles (
    passage_id TEXT NOT NULL,
    vehicle_index INTEGER NOT NULL,
    site_id TEXT NOT NULL,
    seq BIGINT NOT NULL,
    vehicle_id TEXT NOT NULL,
    vehicle_type TEXT,
    mass_kg DOUBLE PRECISION,
    std_kg DOUBLE PRECISION,
    n_axles INTEGER NOT NULL,
    max_axle_n DOUBLE PRECISION,
    lateral_imbalance DOUBLE PRECISION,
    longitudinal_imbalance DOUBLE PRECISION,
    stamp_ns BIGINT NOT NULL,
    PRIMARY KEY (passage_id, vehicle_index)
);
CREATE INDEX vehicles_vehicle ON vehicles (vehicle_id, stamp_ns);
CREATE TABLE vehicle_types (
    vehicle_id TEXT PRIMARY KEY,
    vehicle_type TEXT NOT NULL,
    site_id TEXT NOT NULL,
    seq BIGINT NOT NULL,
    stamp_ns BIGINT NOT NULL
);
CREATE TABLE alarms (
    passage_id TEXT NOT NULL,
    kind TEXT NOT NULL,
    subject TEXT NOT NULL,
    site_id TEXT NOT NULL,
    seq BIGINT NOT NULL,
    severity TEXT NOT NULL,
    value DOUBLE PRECISION,
    limit_value DOUBLE PRECISION,
    unit TEXT NOT NULL,
    message TEXT NOT NULL,
    stamp_ns BIGINT NOT NULL,
    PRIMARY KEY (passage_id, kind, subject)
);
CREATE INDEX alarms_kind_time ON alarms (kind, stamp_ns);
CREATE INDEX alarms_site_time ON alarms (site_id, stamp_ns);
CREATE TABLE health (
    site_id TEXT NOT NULL,
    name TEXT NOT NULL,
    stamp_ns BIGINT NOT NULL,
    seq BIGINT NOT NULL,
    level TEXT NOT NULL,
    message TEXT NOT NULL,
    hardware_id TEXT NOT NULL,
    "values" TEXT NOT NULL,                 -- JSON array of [key, value] pairs
    PRIMARY KEY (site_id, name, stamp_ns)
);
