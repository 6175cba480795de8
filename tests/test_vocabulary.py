"""The vocabularies of the contract against the tables of docs/interfaces.md, and the
estimator's output against the vocabularies."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from wim_msgs_py import vocabulary as vocab
from wim_msgs_py.errors import RecordError
from wim_msgs_py.records import Alarm

PAGE = Path(__file__).resolve().parents[1] / "docs" / "interfaces.md"


def table_words(header: str) -> list[str]:
    """First-column values (backticked) of the table whose header row starts with ``header``."""
    lines = PAGE.read_text().splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.startswith(f"| {header} |"))
    words = []
    for ln in lines[start + 2:]:
        if not ln.startswith("|"):
            break
        m = re.match(r"\| `([^`]+)` \|", ln)
        assert m, f"row without a backticked word: {ln}"
        words.append(m.group(1))
    return words


DROPPED_ROW = "channel_dropped:<rail>:<index>"
FAULT_ROW = "counter_fault:<head>:<n>"


@pytest.mark.parametrize(("header", "enum"), [
    ("passage flag", vocab.PassageFlag), ("axle flag", vocab.AxleFlag),
    ("alarm kind", vocab.AlarmKind), ("not-weighed reason", vocab.NotWeighedReason),
    ("impact status", vocab.ImpactStatus), ("wheel class", vocab.WheelClass),
])
def test_the_page_lists_every_word_once(header, enum):
    words = table_words(header)
    assert len(words) == len(set(words))
    assert set(words) - {DROPPED_ROW, FAULT_ROW} == {m.value for m in enum}
    if enum in (vocab.PassageFlag, vocab.AxleFlag):
        assert DROPPED_ROW in words
    assert (FAULT_ROW in words) == (enum is vocab.PassageFlag)


def test_channel_dropped_round_trip_and_rejects_other_text():
    assert vocab.parse_channel_dropped(vocab.channel_dropped("right", 12)) == ("right", 12)
    for bad in ("channel_dropped:3", "channel_dropped:up:1", "channel_dropped:left:01",
                "channel_dropped:left:"):
        assert vocab.parse_channel_dropped(bad) is None
    with pytest.raises(ValueError):
        vocab.channel_dropped("middle", 1)


def test_an_alarm_of_an_unknown_kind_is_rejected():
    with pytest.raises(RecordError, match=r"alarm\.kind"):
        Alarm("low_confidence", "warn", "axle 1", 1.0, 1.0, "1", "m")


def test_the_estimator_raises_only_words_of_the_vocabulary():
    """Flags written in the estimator's sources are members (a new one must be added there)."""
    src = Path(__file__).resolve().parents[1] / "src" / "wim_estimator"
    known = {m.value for e in (vocab.PassageFlag, vocab.AxleFlag) for m in e}
    for name in ("passage.py", "results.py", "estimate.py"):
        text = (src / name).read_text()
        literal = re.findall(r"flags?\.(?:append|add)\(\"([a-z_]+)\"\)", text)
        assert not literal, f"{name}: flags written as text {literal}"
        used = re.findall(r"(?:PassageFlag|AxleFlag)\.([A-Z_]+)", text)
        assert {getattr(vocab.PassageFlag, u, None) or getattr(vocab.AxleFlag, u)
                for u in used} <= known


def test_the_page_lists_every_track_preset():
    from wim_model.track import TRACK_PRESETS

    assert table_words("preset") == list(TRACK_PRESETS)


def test_every_json_example_of_the_page_is_a_valid_document():
    """The examples are what a stranger copies: each must read with our reader."""
    from wim_msgs_py import jsoncodec

    by_schema = {v: k for k, v in jsoncodec.SCHEMAS.items()}
    blocks = re.findall(r"```json\n(.*?)```", PAGE.read_text(), re.S)
    read = []
    for text in blocks:
        if "..." in text:  # an abridged example
            continue
        schema = re.search(r'"schema":"([^"]+)"', text).group(1)
        jsoncodec.from_json(by_schema[schema], text)
        read.append(schema)
    assert set(read) == set(by_schema)  # one complete example per document kind


def _health_bullet(start: str) -> list[str]:
    """The backticked keys of the Health section's bullet that starts with ``start``."""
    text = PAGE.read_text().split("## Health:", 1)[1].split("\n## ", 1)[0]
    (bullet,) = [b for b in re.split(r"\n- ", text) if b.startswith(start)]
    return [k for k in re.findall(r"`([^`]+)`", bullet) if "<" not in k]


def test_the_page_lists_the_health_keys_the_code_writes():
    """A monitor is written from the page's Health section: the channel and stream keys
    of the conditioning's statuses, and the estimator's strain buffer counters."""
    import dataclasses

    import numpy as np

    from wim_estimator.health import ChannelHealthMonitor, HealthLimits
    from wim_estimator.wheels import StrainStats
    from wim_msgs_py.records import ChannelInfo, SiteInfo

    site = SiteInfo("s", (ChannelInfo("lc_l_00", 0.0),), 1000.0)
    mon = ChannelHealthMonitor(site, HealthLimits(), name_prefix="wim/s/conditioning")
    mon.update(0, 1000.0, np.zeros((1, 10)))
    channel, stream = mon.statuses()
    page = _health_bullet("a channel of the conditioning")
    cut = page.index("blocks")  # "...; its input stream: `blocks`, ..."
    assert page[:cut] == [k for k, _ in channel.values]
    assert page[cut:] == [k for k, _ in stream.values]
    strain = [k for k in _health_bullet("the estimator") if k.startswith("strain.")]
    assert strain == [f"strain.{f.name}" for f in dataclasses.fields(StrainStats)]
