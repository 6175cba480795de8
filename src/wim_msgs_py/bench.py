"""``wim-bench recorder``: recorder throughput and CPU, replay timing (printed figures).

    wim-bench recorder [--json] [--seconds S] [--bag BAG]

1. Throughput: a publisher process sends blocks of 10 channels x 100 samples
   (the pipeline's 1 kHz x 10 channels at 10 Hz) on the raw and conditioned
   topics at 10x the pipeline's rate (100 blocks/s each) to a ``wim-record``
   process; then at higher rates (a sweep) to find the highest rate recorded
   without loss. Loss = sent - recorded in the bag.
2. CPU share of the recorder process at the normal rate (10 blocks/s per topic).
3. Replay at ``--rate 10`` of ``--bag`` (default: a synthetic 20 s bag of the
   pipeline's topics): the replayer's publish-time error against its schedule,
   and the arrival-time error seen by a subscriber in another process.

Every process runs on a private ROS_DOMAIN_ID, UDPv4, localhost discovery.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from wim_msgs_py.bag import BagReader, BagWriter
from wim_msgs_py.cli_io import HelpFormatter

BLOCK_TOPICS = ("/wim/load_cells/raw", "/wim/load_cells/conditioned")
NORMAL_HZ = 10.0  # blocks of 100 samples at 1 kHz
SWEEP_HZ = (300.0, 1000.0, 2000.0)  # blocks/s per topic

_PUBLISHER = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    import rclpy
    from rclpy.serialization import serialize_message
    from wim_msgs_py import topics
    from wim_msgs_py.convert import block_to_msg
    from wim_msgs_py.records import SampleBlock
    rate_hz, seconds = float(sys.argv[1]), float(sys.argv[2])
    rclpy.init()
    node = rclpy.create_node("bench_publisher")
    specs = [topics.RAW_BLOCKS, topics.CONDITIONED_BLOCKS]
    pubs = [node.create_publisher(s.msg_class(), "/" + s.name, s.qos_profile()) for s in specs]
    n = int(rate_hz * seconds) if rate_hz > 0 else 200000
    rng = np.random.default_rng(1)
    names = tuple("lc_l_%02d" % i for i in range(10))
    data = [serialize_message(block_to_msg(SampleBlock(10**18 + k * 10**8, 1000.0, names,
            rng.normal(2e4, 50.0, (10, 100))))) for k in range(min(n, 1000))]
    deadline = time.monotonic() + 30
    while any(p.get_subscription_count() < 1 for p in pubs) and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.5)
    print("start", flush=True)
    t0 = time.monotonic()
    sent = 0
    for k in range(n):
        if rate_hz > 0:
            delay = t0 + k / rate_hz - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        elif time.monotonic() - t0 > seconds:
            break
        for p in pubs:
            p.publish(data[k % len(data)])
            sent += 1
    wall = time.monotonic() - t0
    for p in pubs:
        p.wait_for_all_acked(rclpy.duration.Duration(seconds=10))
    print("sent", sent, len(data[0]), wall, flush=True)
    """
)

_SUBSCRIBER_TOPICS = ("/wim/load_cells/raw", "/wim/axle_counter", "/wim/train_info")


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env.update(
        ROS_DOMAIN_ID=str(201 + os.getpid() % 31),
        FASTDDS_BUILTIN_TRANSPORTS="UDPv4",
        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
        PYTHONUNBUFFERED="1",
    )
    env.pop("ROS_LOCALHOST_ONLY", None)
    return env


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _record_run(tmp: Path, rate_hz: float, seconds: float, tag: str) -> dict[str, Any]:
    """One recorder + publisher run; rate 0 means as fast as possible."""
    env = _env()
    bag = tmp / f"bench_{tag}"
    rec = subprocess.Popen(
        [sys.executable, "-m", "wim_msgs_py.recorder", "--out", str(bag), "--topics",
         *BLOCK_TOPICS, "--discovery-interval", "0.2"],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        start_new_session=True,
    )
    pub = subprocess.Popen(
        [sys.executable, "-c", _PUBLISHER, str(rate_hz), str(seconds)],
        env=env, stdout=subprocess.PIPE, text=True, start_new_session=True,
    )
    try:
        assert pub.stdout.readline().strip() == "start"
        cpu0, t0 = _cpu_s(rec.pid), time.monotonic()
        line = pub.stdout.readline().split()
        cpu1, t1 = _cpu_s(rec.pid), time.monotonic()
        pub.wait(30)
        sent, msg_bytes, pub_wall = int(line[1]), int(line[2]), float(line[3])
    finally:
        for proc in (pub, rec):
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGINT)
        rec.wait(30)
        pub.wait(30)
    reader = BagReader(bag)
    recorded = sum(reader.topics[t].message_count for t in BLOCK_TOPICS if t in reader.topics)
    return {
        "publish_rate_hz_per_topic": rate_hz if rate_hz > 0 else round(sent / 2 / pub_wall, 1),
        "sent": sent,
        "recorded": recorded,
        "lost": sent - recorded,
        "messages_per_s": round(recorded / pub_wall, 1),
        "mb_per_s": round(recorded * msg_bytes / pub_wall / 1e6, 3),
        "message_bytes": msg_bytes,
        "recorder_cpu_percent": round(100 * (cpu1 - cpu0) / (t1 - t0), 1),
        "bag_bytes": sum(f.stat().st_size for f in bag.glob("*.mcap")),
    }


def synthetic_bag(path: Path, seconds: float = 20.0) -> Path:
    """A bag shaped like the pipeline's traffic: blocks at 10 Hz, detections, vehicle reads."""
    from rclpy.serialization import serialize_message

    from wim_msgs_py import topics
    from wim_msgs_py.bag import qos_profile
    from wim_msgs_py.convert import block_to_msg, detection_to_msg, vehicle_to_msg
    from wim_msgs_py.records import AxleDetection, SampleBlock, VehicleRead

    t0 = 1_765_000_000_000_000_000
    names = tuple(f"lc_l_{i:02d}" for i in range(10))
    rng = np.random.default_rng(3)
    with BagWriter(path) as writer:
        for spec in (topics.RAW_BLOCKS, topics.AXLE_COUNTER, topics.TRAIN_INFO):
            writer.add_topic("/" + spec.name, spec.type_name, [qos_profile(**spec.qos.as_dict())])
        events = []
        for k in range(int(seconds * NORMAL_HZ)):
            t = t0 + round(k * 1e9 / NORMAL_HZ)
            block = SampleBlock(t, 1000.0, names, rng.normal(2e4, 50.0, (10, 100)))
            events.append((t, "/wim/load_cells/raw", block_to_msg(block)))
        for k in range(32):  # the paper-8 train: 32 axles
            t = t0 + 5_000_000_000 + k * 150_000_000
            events.append((t, "/wim/axle_counter", detection_to_msg(AxleDetection(t, "entry", k))))
        for k in range(8):
            t = t0 + 4_000_000_000 + k * 600_000_000
            read = VehicleRead(t, f"v{k}", "coach", k, 26.4, (3.7, 6.2, 20.2, 22.7), 20.0)
            events.append((t, "/wim/train_info", vehicle_to_msg(read)))
        for t, name, msg in sorted(events, key=lambda e: e[0]):
            writer.write(name, serialize_message(msg), t)
    return path


_ARRIVALS = textwrap.dedent(
    """
    import sys, time
    import rclpy
    from rclpy.serialization import deserialize_message
    from wim_msgs_py.topics import topic
    from wim_msgs_py.convert import stamp_from_msg
    rclpy.init()
    node = rclpy.create_node("bench_listener")
    names = sys.argv[1:]
    arrivals = []
    def on(name):
        return lambda data: arrivals.append((time.monotonic_ns(), name))
    for name in names:
        spec = topic(name)
        node.create_subscription(spec.msg_class(), name, on(name), spec.qos_profile(), raw=True)
    print("ready", flush=True)
    idle_since = time.monotonic() + 60.0  # the first message may take a while
    seen = 0
    while time.monotonic() - idle_since < 3.0:
        rclpy.spin_once(node, timeout_sec=0.05)
        if len(arrivals) != seen:
            seen, idle_since = len(arrivals), time.monotonic()
    for t, name in arrivals:
        print(t, name, flush=False)
    """
)


def _replay_run(bag: Path, rate: float) -> dict[str, Any]:
    env = _env()
    reader = BagReader(bag)
    wanted = [t for t in _SUBSCRIBER_TOPICS if t in reader.topics]
    # Reliable and in order per topic: the k-th arrival on a topic is its k-th message.
    log_times: dict[str, list[int]] = {t: [] for t in wanted}
    for m in reader.messages(topics=wanted):
        log_times[m.topic].append(m.log_time_ns)
    lis = subprocess.Popen([sys.executable, "-c", _ARRIVALS, *wanted], env=env,
                           stdout=subprocess.PIPE, text=True, start_new_session=True)
    try:
        assert lis.stdout.readline().strip() == "ready"
        out = subprocess.run(
            [sys.executable, "-m", "wim_msgs_py.replay", str(bag), "--rate", str(rate), "--json",
             "--topics", *wanted, "--wait-for-subscribers", "1", "--wait-timeout", "30"],
            env=env, capture_output=True, text=True, timeout=120, check=True,
        )
        lines = lis.communicate(timeout=60)[0].splitlines()
    finally:
        if lis.poll() is None:
            os.killpg(lis.pid, signal.SIGKILL)
    report = json.loads(out.stdout)
    arrivals = []
    seen = dict.fromkeys(wanted, 0)
    for line in lines:
        t, name = line.split()
        arrivals.append((int(t), log_times[name][seen[name]]))
        seen[name] += 1
    arrivals.sort()
    if not arrivals:
        raise RuntimeError(f"replay benchmark: nothing arrived; replay said {out.stdout}")
    t_arr0, t_log0 = arrivals[0]
    # Arrival error against the bag's schedule, anchored so the median offset is the latency.
    offsets = [(ta - t_arr0) - (tl - t_log0) / rate for ta, tl in arrivals]
    latency = statistics.median(offsets)
    errors_ms = sorted(abs(o - latency) / 1e6 for o in offsets)
    return {
        "rate": rate,
        "messages_played": report["messages"],
        "messages_received": len(arrivals),
        "bag_span_s": report["bag_span_s"],
        "wall_s": report["wall_s"],
        "publish_error_ms": {k: round(v, 4) for k, v in report["timing_error_ms"].items()},
        "arrival_jitter_ms": {
            "median": round(statistics.median(errors_ms), 4),
            "p95": round(errors_ms[int(0.95 * (len(errors_ms) - 1))], 4),
            "max": round(errors_ms[-1], 4),
        },
    }


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="wim-bench recorder", description=__doc__.split("\n\n")[0],
                                formatter_class=HelpFormatter)
    p.add_argument("--json", action="store_true")
    p.add_argument("--seconds", type=float, default=5.0, help="length of each recording run")
    p.add_argument("--bag", type=Path, help="bag to replay (default: a synthetic one)")
    args = p.parse_args(list(sys.argv[1:] if argv is None else argv))
    with tempfile.TemporaryDirectory(prefix="wim_bench_") as tmp_dir:
        tmp = Path(tmp_dir)
        results: dict[str, Any] = {
            "ten_x": _record_run(tmp, 10 * NORMAL_HZ, args.seconds, "10x"),
            "normal": _record_run(tmp, NORMAL_HZ, args.seconds, "1x"),
            "sweep": [_record_run(tmp, hz, 3.0, f"sweep{hz:g}") for hz in SWEEP_HZ],
        }
        lossless = [r for r in results["sweep"] if r["lost"] == 0]
        results["max_lossless"] = max(lossless, key=lambda r: r["messages_per_s"], default=None)
        bag = args.bag or synthetic_bag(tmp / "replay_src")
        results["replay"] = _replay_run(bag, 10.0)
    normal_bps = 2 * NORMAL_HZ * results["normal"]["message_bytes"]
    results["pipeline_rate_mb_per_s"] = round(normal_bps / 1e6, 3)
    if args.json:
        print(json.dumps(results, indent=2))
        return 0
    print(f"pipeline data rate (raw + conditioned blocks, 1 kHz x 10 ch): "
          f"{results['pipeline_rate_mb_per_s']} MB/s, {2 * NORMAL_HZ:g} messages/s")
    runs = [("10x rate", results["ten_x"]), ("normal rate", results["normal"])]
    runs += [("sweep", r) for r in results["sweep"]]
    for label, r in runs:
        print(f"recorder at {label} ({r['publish_rate_hz_per_topic']} blocks/s per topic): "
              f"{r['messages_per_s']} messages/s, {r['mb_per_s']} MB/s, sent {r['sent']}, "
              f"recorded {r['recorded']}, lost {r['lost']}, "
              f"recorder CPU {r['recorder_cpu_percent']} % of a core")
    best = results["max_lossless"]
    if best is not None:
        print(f"highest rate recorded without loss: {best['messages_per_s']} messages/s, "
              f"{best['mb_per_s']} MB/s "
              f"({best['mb_per_s'] / results['pipeline_rate_mb_per_s']:.0f}x the pipeline)")
    r = results["replay"]
    print(f"replay at --rate {r['rate']:g}: {r['messages_played']} played, "
          f"{r['messages_received']} received; publish error ms median "
          f"{r['publish_error_ms']['median']}, p95 {r['publish_error_ms']['p95']}, max "
          f"{r['publish_error_ms']['max']}; arrival jitter ms median "
          f"{r['arrival_jitter_ms']['median']}, p95 {r['arrival_jitter_ms']['p95']}, max "
          f"{r['arrival_jitter_ms']['max']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
