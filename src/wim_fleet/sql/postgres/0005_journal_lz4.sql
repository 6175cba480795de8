-- A report (~20 kB of JSON) is compressed as it is stored: lz4 costs the server a
-- third of what the default pglz does, per report ingested. New rows only.
ALTER TABLE journal ALTER COLUMN body SET COMPRESSION lz4;
