"""Added latency of the ROS 2 bridge hop: omnizen topic -> rmw_zenoh-format ROS topic.

Setup: a private router, the bridge as its own process (`noderun omnizen.bridge.bridge_node:BridgeNode`),
and this process, which publishes omnizen messages and listens both to the omnizen topic
(direct) and to the ROS key the bridge republishes it on. Both arrivals are timed on this
process's clock, so the added latency of one sample is t(ROS) - t(direct): the bridge's
decode, conversion, CDR encode and the second Zenoh hop. Samples are paced (one every
`--period` s) and matched by their header stamp.

    .venv/bin/python benchmarks/bench_bridge.py [--samples 2000] [--period 0.002]

Writes benchmarks/results/bridge.md and bridge.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from omnizen.bridge import convert
from omnizen.bridge.rmw_zenoh import topic_keyexpr
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.node import Node, topic_key
from omnizen.stack.runtime.supervisor import dies_with_this_process
from omnizen.stack.runtime.testing import private_network
from omnizen.stack.runtime.transport import TransportConfig, open_session

RESULTS = Path(__file__).resolve().parent / "results"


def cases() -> list[tuple[str, str, str, str, msgs.Message]]:
    """(label, omnizen topic, ROS topic, ROS type, message) per payload size."""
    odom = msgs.Odometry(pose=[1.0, 2.0, 0.3], twist=[0.2, 0.0, 0.1], pose_covariance=np.eye(3) * 0.01)
    odom.header.frame = "odom"
    scan = msgs.LaserScan(angle_min=-np.pi, angle_increment=2 * np.pi / 360, range_min=0.12, range_max=8.0,
                          ranges=np.random.default_rng(1).uniform(0.2, 8.0, 360).astype(np.float32))
    grid = msgs.OccupancyGrid(resolution=0.05, origin=[-5.0, -5.0, 0.0],
                              data=np.random.default_rng(2).choice([-1, 0, 100], size=(200, 200)).astype(np.int8))
    grid.header.frame = "map"
    return [
        ("odometry (state/pose -> /odom)", "state/pose", "/odom", "nav_msgs/msg/Odometry", odom),
        ("360-beam scan (sensors/scan -> /scan)", "sensors/scan", "/scan", "sensor_msgs/msg/LaserScan", scan),
        ("200x200 grid (map -> /map)", "map", "/map", "nav_msgs/msg/OccupancyGrid", grid),
    ]


class Arrivals:
    """perf_counter arrival time per stamp (ns integer key) on one key expression."""

    def __init__(self, decode: object) -> None:
        self.times: dict[int, float] = {}
        self.decode = decode
        self.lock = threading.Lock()

    def __call__(self, sample: zenoh.Sample) -> None:
        t = time.perf_counter()
        stamp_ns = self.decode(sample.payload.to_bytes())  # type: ignore[operator]
        with self.lock:
            self.times.setdefault(stamp_ns, t)


def omnizen_stamp(raw: bytes) -> int:
    return round(msgs.decode(raw).header.stamp * 1e9)


def ros_stamp(ros_type: str):  # noqa: ANN201
    def decode(raw: bytes) -> int:
        h = convert.deserialize(raw, ros_type).header.stamp
        return int(h.sec) * 1_000_000_000 + int(h.nanosec)
    return decode


def cpu_cost(msg: msgs.Message, ros_type: str, n: int = 300) -> float:
    """Median µs of the bridge's own work for one message: msgpack decode, convert, CDR encode."""
    from omnizen.bridge.frames import Frames

    frames = Frames()
    build = {
        "nav_msgs/msg/Odometry": lambda m: convert.odometry_to_ros(m, frames),
        "sensor_msgs/msg/LaserScan": lambda m: convert.scan_to_ros(m, "laser", 0.1),
        "nav_msgs/msg/OccupancyGrid": lambda m: convert.grid_to_ros(m, frames),
    }[ros_type]
    raw = msg.encode()
    times = []
    for _ in range(n):
        t = time.perf_counter()
        convert.serialize(build(type(msg).decode(raw)))
        times.append(time.perf_counter() - t)
    return float(np.median(times) * 1e6)


def percentiles(us: np.ndarray) -> dict[str, float]:
    return {"p50": float(np.percentile(us, 50)), "p90": float(np.percentile(us, 90)),
            "p99": float(np.percentile(us, 99)), "max": float(us.max())}


def run(samples: int, period: float, warmup: int) -> dict[str, object]:
    transport, ns = private_network()
    router = open_session(TransportConfig(connect=[], listen=transport.connect, mode="router").zenoh_config())
    env = {**os.environ, **transport.to_env(), "OMNIZEN_NS": ns}
    bridge = subprocess.Popen(
        [sys.executable, "-m", "omnizen.stack.runtime.noderun", "omnizen.bridge.bridge_node:BridgeNode", "--ns", ns],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        preexec_fn=dies_with_this_process(),
    )
    node = Node("bench", ns=ns, transport=transport)
    results: dict[str, object] = {}
    try:
        assert bridge.stderr is not None
        seen = ""
        while "bridge up" not in seen:
            line = bridge.stderr.readline()
            if not line:
                raise RuntimeError(f"bridge did not start:\n{seen}")
            seen += line
        threading.Thread(target=bridge.stderr.read, daemon=True).start()  # keep the pipe drained
        time.sleep(1.5)  # let gossip open the direct peer links
        for label, topic, ros_topic, ros_type, msg in cases():
            direct, bridged = Arrivals(omnizen_stamp), Arrivals(ros_stamp(ros_type))
            key = topic_keyexpr(0, ros_topic, ros_type, convert.type_hash(ros_type))
            subs = [node.session.declare_subscriber(topic_key(ns, topic), direct),
                    node.session.declare_subscriber(key, bridged)]
            pub = node.publisher(topic, type(msg), latched=False)
            time.sleep(0.5)
            sent: list[int] = []
            next_t = time.perf_counter()
            for i in range(warmup + samples):
                stamp = 1.0 + i * 1e-3
                pub.publish(msg, stamp=stamp)
                if i >= warmup:
                    sent.append(round(stamp * 1e9))
                next_t += period
                time.sleep(max(0.0, next_t - time.perf_counter()))
            time.sleep(0.5)
            for s in subs:
                s.undeclare()
            pairs = [(direct.times[k], bridged.times[k]) for k in sent if k in direct.times and k in bridged.times]
            added = np.array([(b - d) * 1e6 for d, b in pairs])
            direct_lat = len(pairs)
            results[label] = {
                "samples_sent": len(sent), "matched": direct_lat,
                "lost_on_ros_side": sum(1 for k in sent if k not in bridged.times),
                "payload_bytes_omnizen": len(msg.encode()),
                "bridge_cpu_us_per_message": cpu_cost(msg, ros_type),
                "added_latency_us": percentiles(added) if len(added) else None,
            }
            print(f"{label}: matched {len(pairs)}/{len(sent)}, added p50 "
                  f"{np.percentile(added, 50):.0f} us, p99 {np.percentile(added, 99):.0f} us", flush=True)
    finally:
        node.close()
        bridge.send_signal(signal.SIGTERM)
        try:
            bridge.wait(timeout=10)
        except subprocess.TimeoutExpired:
            bridge.kill()
        router.close()
    return results


def write(results: dict[str, object], args: argparse.Namespace) -> None:
    RESULTS.mkdir(exist_ok=True)
    meta = {"python": platform.python_version(), "machine": platform.machine(), "cpus": os.cpu_count(),
            "load_average_1min_at_end": round(os.getloadavg()[0], 2),
            "zenoh": getattr(zenoh, "__version__", "1.x"), "samples": args.samples, "period_s": args.period}
    (RESULTS / "bridge.json").write_text(json.dumps({"meta": meta, "results": results}, indent=2) + "\n")
    lines = [
        "# ROS 2 bridge: added latency of the bridge hop",
        "",
        "omnizen topic -> bridge process (decode msgpack, convert, CDR encode, attachment) -> rmw_zenoh key;",
        "added latency = arrival on the ROS key - arrival on the omnizen topic, both timed in one",
        f"listening process. {args.samples} paced samples (one per {args.period * 1e3:.0f} ms) after "
        f"{args.warmup} warm-up, loopback, router + bridge + benchmark as 3 processes on "
        f"{meta['cpus']} vCPUs shared with other work (1-min load average {meta['load_average_1min_at_end']} "
        "at the end): the tail is mostly scheduling, compare within one run. \"bridge CPU\" is the",
        "median in-process cost of the bridge's own work per message (msgpack decode, conversion,",
        "CDR encode), without transport.",
        "",
        "| payload | omnizen bytes | matched | lost | added p50 (µs) | p90 | p99 | max | bridge CPU (µs) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for label, r in results.items():
        assert isinstance(r, dict)
        a = r["added_latency_us"] or {"p50": float("nan"), "p90": float("nan"), "p99": float("nan"),
                                      "max": float("nan")}
        lines.append(f"| {label} | {r['payload_bytes_omnizen']} | {r['matched']}/{r['samples_sent']} | "
                     f"{r['lost_on_ros_side']} | {a['p50']:.0f} | {a['p90']:.0f} | {a['p99']:.0f} | {a['max']:.0f} | "
                     f"{r['bridge_cpu_us_per_message']:.0f} |")
    lines += ["", f"Python {meta['python']}, {meta['machine']}; written by benchmarks/bench_bridge.py.", ""]
    (RESULTS / "bridge.md").write_text("\n".join(lines))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--samples", type=int, default=2000)
    p.add_argument("--warmup", type=int, default=200)
    p.add_argument("--period", type=float, default=0.005, help="s between samples (200 Hz: above any bridged rate)")
    args = p.parse_args()
    results = run(args.samples, args.period, args.warmup)
    write(results, args)
    print((RESULTS / "bridge.md").read_text())


if __name__ == "__main__":
    main()
