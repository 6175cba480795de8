"""The shipped bags (bags/): open in rosbags, mcap_ros2 and ours, hold what bags/README.md
says, carry decodable truth, and paper-8's is what the simulator gives again."""

from __future__ import annotations

import itertools
import json
import re
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from wim_msgs_py.bag import BagReader
from wim_msgs_py.bagio import read_records_bag
from wim_msgs_py.jsoncodec import from_json
from wim_msgs_py.records import TrainTruth, truth_in
from wim_sim.cli import main as wim_sim
from wim_sim.run import iter_blocks, run_scenario
from wim_sim.scenario import load_scenario

BAGS = Path(__file__).resolve().parents[1] / "bags"
NAMES = ("paper-8", "traffic-3")


def readme_counts() -> dict[str, dict[str, int]]:
    """bag -> topic -> message count, from the tables of bags/README.md."""
    out: dict[str, dict[str, int]] = {}
    bag = None
    for line in (BAGS / "README.md").read_text(encoding="utf-8").splitlines():
        if line.startswith("## "):
            bag = line[3:].strip()
        m = re.fullmatch(r"\| `(/[^`]+)` \| `[^`]+` \| (\d+) \|", line)
        if m and bag:
            out.setdefault(bag, {})[m.group(1)] = int(m.group(2))
    return out


@pytest.fixture(scope="module")
def records() -> dict:
    return {name: read_records_bag(BAGS / name, lenient=False) for name in NAMES}


def test_the_bags_are_small():
    total = sum(f.stat().st_size for f in BAGS.rglob("*") if f.is_file())
    assert total < 4e6


@pytest.mark.parametrize("name", NAMES)
def test_rosbags_opens_directory_and_bare_file_with_the_readme_counts(name):
    store = get_typestore(Stores.ROS2_JAZZY)
    expected = readme_counts()[name]
    bag = BAGS / name
    for path in (bag, *sorted(bag.glob("*.mcap"))):
        counts: dict[str, int] = {}
        with AnyReader([path], default_typestore=store) as reader:
            for conn, _t, raw in reader.messages():
                reader.deserialize(raw, conn.msgtype)
                counts[conn.topic] = counts.get(conn.topic, 0) + 1
        assert counts == expected, path


@pytest.mark.parametrize("name", NAMES)
def test_mcap_ros2_decodes_every_message(name):
    (path,) = (BAGS / name).glob("*.mcap")
    n = 0
    with path.open("rb") as f:
        for _s, _c, _m, msg in make_reader(f, decoder_factories=[DecoderFactory()]) \
                .iter_decoded_messages():
            n += msg is not None
    assert n == sum(readme_counts()[name].values())


@pytest.mark.parametrize("name", NAMES)
def test_our_readers_give_the_readme_counts_without_damage(name, records):
    reader = BagReader(BAGS / name)
    assert {t.name: t.message_count for t in reader.topics.values()} == readme_counts()[name]
    rec = records[name]
    assert rec.problems == () and rec.rejected == {}
    counts = readme_counts()[name]
    assert len(rec.blocks) == counts["/wim/load_cells/raw"]
    assert len(rec.detections) == counts["/wim/axle_counter"]
    assert len(rec.vehicle_reads) == counts["/wim/train_info"]
    assert len(rec.truths) == counts["/wim/truth"]
    # One continuous acquisition: every block follows the previous without a gap.
    assert all(b.gap_samples(a) == 0 for a, b in itertools.pairwise(rec.blocks))


@pytest.mark.parametrize("name", NAMES)
def test_truth_topic_decodes_in_rosbags_to_our_truths(name, records):
    store = get_typestore(Stores.ROS2_JAZZY)
    with AnyReader([BAGS / name], default_typestore=store) as reader:
        conns = [c for c in reader.connections if c.topic == "/wim/truth"]
        docs = [reader.deserialize(raw, c.msgtype).data for c, _t, raw in reader.messages(conns)]
    truths = tuple(from_json(TrainTruth, d) for d in docs)
    assert truths == records[name].truths
    for d, t in zip(docs, truths, strict=True):
        assert json.loads(d)["schema"] == "wim/train_truth/1"
        # Static loads: the wheels carry the axle (one rail instrumented, half each).
        assert all(abs(a.left_n + a.right_n - a.load_n) <= 1e-9 * a.load_n for a in t.axles)


def test_traffic_trains_are_separated_by_empty_track(records):
    rec = records["traffic-3"]
    assert len({t.train_id for t in rec.truths}) == 3
    for t in rec.truths:
        assert truth_in(rec.truths, t.stamp_ns - 10**9, t.stamp_ns + 10**9) is t
    assert truth_in(rec.truths, rec.truths[0].stamp_ns, rec.truths[-1].stamp_ns + 1) is None
    stamps = np.array([b.stamp_ns for b in rec.blocks])
    data = np.concatenate([b.data for b in rec.blocks], axis=1)
    t_ns = stamps[0] + np.arange(data.shape[1]) * 1_000_000
    events = sorted([d.stamp_ns for d in rec.detections] + [v.stamp_ns for v in rec.vehicle_reads])
    gaps = [(a, b) for a, b in itertools.pairwise(events) if b - a > 5e9]
    assert len(gaps) == 2  # three trains, two quiet spells
    limit = 100e3 * (0.05 + 0.002)  # noise 5 % + bias 0.2 % of the 100 kN range
    for a, b in gaps:
        # Well after the last axle left the section and before the next train comes.
        quiet = (t_ns > a + 2_000_000_000) & (t_ns < b - 2_000_000_000)
        assert quiet.sum() > 3000
        q = data[:, quiet]
        assert np.abs(q).max() <= limit
        assert np.abs(q.mean(axis=1)).max() < 500.0  # zero load: only the small bias is left
        # White noise, uniform in +-5 kN: standard deviation 5 kN / sqrt(3).
        assert np.allclose(q.std(axis=1), 5e3 / np.sqrt(3), rtol=0.05)


def _same_blocks(got: tuple, want: tuple) -> None:
    """Blocks equal in time, rate and channels, their samples to 1 uN: the simulation's
    floating point differs between CPU types by ~3e-9 N (the shipped bag was written on
    another machine than some that run this; an AMD EPYC differs in 26 of its 34 blocks)."""
    assert len(got) == len(want)
    for a, b in zip(got, want, strict=True):
        assert (a.stamp_ns, a.rate_hz, a.channels) == (b.stamp_ns, b.rate_hz, b.channels)
        np.testing.assert_allclose(a.data, b.data, rtol=0.0, atol=1e-6)


def test_paper8_bag_is_the_scenario_run_again(records, tmp_path):
    run = run_scenario(load_scenario("paper-8"))
    rec = records["paper-8"]
    _same_blocks(rec.blocks, tuple(iter_blocks(run, 100)))
    assert rec.site == run.site and rec.truth == run.truth
    assert rec.detections == run.detections and rec.vehicle_reads == run.vehicle_reads
    # `wim-sim run --bag` writes the same bag as shipped (to the CPU's rounding), and on one
    # machine the same bag byte for byte every time
    for out in ("a", "b"):
        bag = str(tmp_path / out / "paper-8")
        assert wim_sim(["run", "paper-8", "--bag", bag, "--quiet"]) == 0
    (shipped,) = (BAGS / "paper-8").glob("*.mcap")
    assert (tmp_path / "a" / "paper-8" / shipped.name).read_bytes() == \
        (tmp_path / "b" / "paper-8" / shipped.name).read_bytes()
    written = read_records_bag(tmp_path / "a" / "paper-8", lenient=False)
    _same_blocks(written.blocks, rec.blocks)
    assert (written.site, written.truth, written.detections, written.vehicle_reads) == \
        (rec.site, rec.truth, rec.detections, rec.vehicle_reads)


def test_wim_sim_run_writes_files_and_bag_together_and_wants_one(tmp_path, capsys):
    assert wim_sim(["run", "paper-8", "--set", "model=a", "--quiet", "--out",
                    str(tmp_path / "run"), "--bag", str(tmp_path / "bag")]) == 0
    assert (tmp_path / "run" / "site.json").exists()
    assert len(read_records_bag(tmp_path / "bag").blocks) > 0
    with pytest.raises(SystemExit) as done:
        wim_sim(["run", "paper-8"])
    assert done.value.code == 2 and "--bag" in capsys.readouterr().err
