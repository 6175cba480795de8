-- Entries the central could not file: a report whose projection is refused (a value
-- beyond a column, a text no column holds) or whose rows the database refuses. Kept
-- here, as received (bytes: whatever they hold), with the reason, so one bad entry is
-- accounted for and the site's delivery goes on after it.
CREATE TABLE quarantine (
    site_id TEXT NOT NULL,
    seq BIGINT NOT NULL,
    kind TEXT NOT NULL,
    key TEXT NOT NULL,
    body BYTEA NOT NULL,
    reason TEXT NOT NULL,
    received_at TIMESTAMPTZ NOT NULL DEFAULT now(),
    PRIMARY KEY (site_id, seq)
);
GRANT SELECT ON quarantine TO wim_dashboard;
GRANT INSERT ON quarantine TO wim_site_writer;
ALTER TABLE quarantine ENABLE ROW LEVEL SECURITY;
CREATE POLICY own_site ON quarantine FOR INSERT TO wim_site_writer
    WITH CHECK (site_id = (SELECT wim_current_site()));
CREATE POLICY read_all ON quarantine FOR SELECT TO wim_dashboard USING (true);
