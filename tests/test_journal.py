"""The estimator's journal: what a restarted estimator learns of the one that died."""

from wim_estimator.journal import Journal


def test_what_was_in_progress_is_read_once_by_the_next_estimator(tmp_path):
    path = tmp_path / "journal.json"
    j = Journal(path)
    j.in_flight["s-5"] = ("s-5", 1, 9, False)
    j.write("s", [("s-20", 15, 22, True)])
    again = Journal(path)
    assert again.read("s") == [("s-20", 15, 22, True), ("s-5", 1, 9, False)]
    assert Journal(path).read("s") == []  # reported once: the file is emptied


def test_a_damaged_or_foreign_journal_reads_as_empty(tmp_path):
    path = tmp_path / "journal.json"
    Journal(path).write("other-site", [("o-1", 1, 2, True)])
    assert Journal(path).read("s") == []
    path.write_text('{"site_id": "s", "passages": [[1, 2]]')  # cut short
    assert Journal(path).read("s") == []
    assert Journal(tmp_path / "missing.json").read("s") == []


def test_a_passage_that_closes_is_written_at_once_its_moving_end_later(tmp_path):
    path = tmp_path / "journal.json"
    j = Journal(path)
    j.write("s", [("s-1", 1, 5, True)])
    j.write("s", [("s-1", 1, 6, True)])  # only the end moved: waits for REFRESH_S
    assert Journal(path).read("s") == [("s-1", 1, 5, True)]
    j = Journal(path)
    j.write("s", [("s-1", 1, 5, True)])
    j.in_flight["s-1"] = ("s-1", 1, 9, False)  # closed, being solved: a kill must know
    j.write("s", [])
    assert Journal(path).read("s") == [("s-1", 1, 9, False)]
