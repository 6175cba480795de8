-- The central store: every site's journal (as received, keyed by site and the
-- site's sequence) and its projections.
CREATE TABLE journal (
    site_id TEXT NOT NULL,
    seq BIGINT NOT NULL,
    kind TEXT NOT NULL CHECK (kind IN ('passage', 'alarm', 'health', 'vehicle')),
    key TEXT NOT NULL,
    stamp_ns BIGINT NOT NULL,
    body TEXT NOT NULL,
    received_at TIMESTAMPTZ NOT NULL DEFAULT now(),
    PRIMARY KEY (site_id, seq),
    UNIQUE (site_id, key)
);
CREATE INDEX journal_stamp ON journal (stamp_ns);
