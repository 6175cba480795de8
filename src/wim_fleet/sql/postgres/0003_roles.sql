-- Who may do what. Sites write (INSERT only, and only rows of their own site_id);
-- the dashboard reads. Row-level security holds the site rule in the database
-- itself, so a bug in the ingest cannot file one site's passages under another.
DO $$ BEGIN
    IF NOT EXISTS (SELECT FROM pg_roles WHERE rolname = 'wim_site_writer') THEN
        CREATE ROLE wim_site_writer NOLOGIN;
    END IF;
    IF NOT EXISTS (SELECT FROM pg_roles WHERE rolname = 'wim_dashboard') THEN
        CREATE ROLE wim_dashboard LOGIN;
    END IF;
END $$;
CREATE TABLE site_roles (
    role_name TEXT PRIMARY KEY,
    site_id TEXT NOT NULL UNIQUE
);
CREATE FUNCTION wim_current_site() RETURNS TEXT LANGUAGE sql STABLE AS
    $$ SELECT site_id FROM site_roles WHERE role_name = current_user $$;
GRANT SELECT ON site_roles TO wim_site_writer;
GRANT SELECT ON journal, passages, axles, vehicles, vehicle_types, alarms, health, site_roles
    TO wim_dashboard;
GRANT INSERT ON journal, passages, axles, vehicles, vehicle_types, alarms, health
    TO wim_site_writer;
-- (SELECT wim_current_site()): evaluated once per statement, not once per row.
ALTER TABLE journal ENABLE ROW LEVEL SECURITY;
ALTER TABLE passages ENABLE ROW LEVEL SECURITY;
ALTER TABLE axles ENABLE ROW LEVEL SECURITY;
ALTER TABLE vehicles ENABLE ROW LEVEL SECURITY;
ALTER TABLE vehicle_types ENABLE ROW LEVEL SECURITY;
ALTER TABLE alarms ENABLE ROW LEVEL SECURITY;
ALTER TABLE health ENABLE ROW LEVEL SECURITY;
CREATE POLICY own_site ON journal FOR INSERT TO wim_site_writer
    WITH CHECK (site_id = (SELECT wim_current_site()));
CREATE POLICY own_site ON passages FOR INSERT TO wim_site_writer
    WITH CHECK (site_id = (SELECT wim_current_site()));
CREATE POLICY own_site ON axles FOR INSERT TO wim_site_writer
    WITH CHECK (site_id = (SELECT wim_current_site()));
CREATE POLICY own_site ON vehicles FOR INSERT TO wim_site_writer
    WITH CHECK (site_id = (SELECT wim_current_site()));
CREATE POLICY own_site ON vehicle_types FOR INSERT TO wim_site_writer
    WITH CHECK (site_id = (SELECT wim_current_site()));
CREATE POLICY own_site ON alarms FOR INSERT TO wim_site_writer
    WITH CHECK (site_id = (SELECT wim_current_site()));
CREATE POLICY own_site ON health FOR INSERT TO wim_site_writer
    WITH CHECK (site_id = (SELECT wim_current_site()));
CREATE POLICY read_all ON journal FOR SELECT TO wim_dashboard USING (true);
CREATE POLICY read_all ON passages FOR SELECT TO wim_dashboard USING (true);
CREATE POLICY read_all ON axles FOR SELECT TO wim_dashboard USING (true);
CREATE POLICY read_all ON vehicles FOR SELECT TO wim_dashboard USING (true);
CREATE POLICY read_all ON vehicle_types FOR SELECT TO wim_dashboard USING (true);
CREATE POLICY read_all ON alarms FOR SELECT TO wim_dashboard USING (true);
CREATE POLICY read_all ON health FOR SELECT TO wim_dashboard USING (true);
