-- The site store: the journal (every record as received, in delivery order) and
-- its projections. Every projected row names the journal entry (seq) it came from.
CREATE TABLE journal (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,  -- never reused, even after pruning
    site_id TEXT NOT NULL,
    kind TEXT NOT NULL CHECK (kind IN ('passage', 'alarm', 'health', 'vehicle')),
    key TEXT NOT NULL UNIQUE,               -- idempotency: passage_id, alarm or health key
    stamp_ns INTEGER NOT NULL,
    body TEXT NOT NULL                      -- the document as received
);
CREATE INDEX journal_stamp ON journal (stamp_ns);
CREATE TABLE delivery (
    site_id TEXT PRIMARY KEY,
    delivered_seq INTEGER NOT NULL          -- the central holds every entry up to here
);
