-- The wheels table under the same rules as the other projections (0003_roles).
GRANT SELECT ON wheels TO wim_dashboard;
GRANT INSERT ON wheels TO wim_site_writer;
ALTER TABLE wheels ENABLE ROW LEVEL SECURITY;
CREATE POLICY own_site ON wheels FOR INSERT TO wim_site_writer
    WITH CHECK (site_id = (SELECT wim_current_site()));
CREATE POLICY read_all ON wheels FOR SELECT TO wim_dashboard USING (true);
