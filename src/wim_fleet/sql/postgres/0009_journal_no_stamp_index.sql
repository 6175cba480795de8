-- The journal is never read by time at the central (a site prunes its own by time):
-- one index less for each of the ~10 entries a passage brings.
DROP INDEX journal_stamp;
