-- The per-wheel impact results of wim/passage_report/3 (rail shear bridges). A report
-- of an earlier version, or of a site without impact channels, has none: its
-- passage's impact_status says so ('no_impact_channels': not measured).
ALTER TABLE passages ADD COLUMN impact_status TEXT NOT NULL DEFAULT 'no_impact_channels';
CREATE TABLE wheels (
    passage_id TEXT NOT NULL,
    axle_index INTEGER NOT NULL,
    rail TEXT NOT NULL,                     -- 'left' or 'right'
    site_id TEXT NOT NULL,
    seq BIGINT NOT NULL,
    vehicle_index INTEGER NOT NULL,
    vehicle_id TEXT NOT NULL,
    vehicle_axle INTEGER NOT NULL,          -- 0-based place of the axle in its vehicle
    wheel_class TEXT NOT NULL,              -- round, flat, out_of_round, not_read
    peak_force_n DOUBLE PRECISION,
    static_load_n DOUBLE PRECISION,
    dynamic_ratio DOUBLE PRECISION,
    n_impacts INTEGER NOT NULL,
    flat_length_m DOUBLE PRECISION,
    flat_length_std_m DOUBLE PRECISION,
    coverage DOUBLE PRECISION,
    stamp_ns BIGINT NOT NULL,               -- the axle's time over the site
    PRIMARY KEY (passage_id, axle_index, rail)
);
