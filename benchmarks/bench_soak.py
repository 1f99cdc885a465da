"""Soak: a long free-running run of the real process group, for leaks, lost messages and log growth.

Issue 18, part 5: wall-follow laps of the room at max speed for `--minutes` (default 30),
reporting each node's RSS growth after the first minute (target < 10 %), the messages lost
on reliable topics (target 0) and the log output.

The run is `omnizen scenario room --behaviour wallfollow --free-run --speed max` with
`--laps` set beyond reach (LAPS), so the robot never stops lapping: the scenario runner
builds configs/wallfollow.toml (sim, kinematics, fusion, wallfollow; the robot's own sensors,
encoders + sonar + IR, no GPS, no compass) and runs it through the supervisor, one process per
node, and tells the estimators the start pose as it always does. The run ends at the wall
timeout, which this benchmark sets to `--minutes` after sim time starts.

Measured, besides the run:
- RSS (VmRSS) of every node process and of the router, every `--sample-s` (10 s);
  growth per node = last sample against the first sample at 1 minute after the start;
- lost messages: every publisher in this stack is Zenoh-reliable (zenoh's default; none
  sets another), and none blocks when free-running (`block` is lockstep's: node.py), so a
  full queue drops. An observer session of this benchmark subscribes to every topic of
  the group (`{ns}/**`, a FIFO drained in batches, no Python callback per sample) and counts
  header-seq gaps per (topic, publisher); the publisher is the sample's Zenoh source (the
  timestamp's id), named after the node whose publisher token is the topic's only one.
  The nodes' own drop reports are counted from their logs ("dropped invalid message",
  "callback failed"), with every warning and error;
- log size: the supervisor tees each node's output to a file (NodeConfig.log_file): bytes
  per node, in all and per minute;
- sim real-time factor per minute, laps (the wall-follow node's "lap completed" lines),
  distance travelled and collisions (truth, read only here, to judge).

Run: .venv/bin/python benchmarks/bench_soak.py [--minutes 30] [--sample-s 10] [--out soak]
Writes benchmarks/results/<out>.md and <out>.json. Not in CI: `make bench` runs it.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import statistics
import sys
import tempfile
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import msgpack
import zenoh

from omnizen.stack.evaluation.scenario import ScenarioOptions, ScenarioResult, ScenarioRunner
from omnizen.stack.evaluation.soak import (
    ROUTER,
    SeqGaps,
    group_processes,
    growth,
    process_usage,
    slope_per_hour,
)
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.testing import private_network
from omnizen.stack.runtime.transport import TransportConfig, open_session, tcp_endpoint_open

RESULTS = Path(__file__).resolve().parent / "results"
WORLD = "room"
LAPS = 1_000_000  # "end after N laps", set beyond reach: the lap count is logged, the run never ends by it
RSS_TARGET_PCT = 10.0  # growth after the first minute
LOST_TARGET = 0
BASELINE_S = 60.0  # RSS growth is measured from the sample at this wall time after the start
LATE_S = 600.0  # the late trend: RSS slope from here on (a step early on, or growth that goes on?)
STARTUP_S = 180.0  # wall s the group may take to start before the soak's own clock runs
NODE_DROP_LINES = ("dropped invalid message", "callback failed")


@dataclass
class Minute:
    """One progress line: what the run did in one minute of wall time."""

    minute: int
    wall_s: float
    sim_s: float
    rtf: float
    laps: int
    distance_m: float
    collisions: int
    lost: int
    received: int
    rss_mib: dict[str, float]
    log_bytes: int


@dataclass
class Monitor:
    """The benchmark's observer: every topic of the namespace, seq gaps, clock, truth, contacts."""

    transport: TransportConfig
    ns: str
    gaps: SeqGaps = field(default_factory=SeqGaps)
    sim_time: float = 0.0
    distance_m: float = 0.0
    collisions: int = 0
    undecodable: int = 0
    no_source: int = 0  # samples without a timestamp (no publisher id): counted under "?"
    publishers: dict[str, set[str]] = field(default_factory=dict)  # topic -> publishing nodes
    _last_xy: tuple[float, float] | None = None

    def open(self) -> None:
        self.session = open_session(self.transport.zenoh_config())
        self.sub = self.session.declare_subscriber(f"{self.ns}/**", zenoh.handlers.FifoChannel(1 << 16))
        pub_prefix = f"{self.ns}/@pub/"

        def on_token(sample: zenoh.Sample) -> None:
            if sample.kind != zenoh.SampleKind.PUT:
                return
            node, _kind, topic = str(sample.key_expr)[len(pub_prefix):].split("/", 2)
            self.publishers.setdefault(topic, set()).add(node)

        self.tokens = self.session.liveliness().declare_subscriber(pub_prefix + "**", on_token, history=True)

    def drain(self) -> None:
        prefix = len(self.ns) + 1
        while (sample := self.sub.try_recv()) is not None:
            topic = str(sample.key_expr)[prefix:]
            payload = sample.payload.to_bytes()
            try:
                body = msgpack.unpackb(payload)
                seq = int(body["header"]["seq"])
            except Exception:
                self.undecodable += 1
                continue
            ts = sample.timestamp
            if ts is None:
                self.no_source += 1
            self.gaps.add(topic, str(ts.get_id()) if ts is not None else "?", seq)
            if topic == "clock":
                self.sim_time = max(self.sim_time, float(body["time"]))
            elif topic == "sim/truth":
                x, y, _ = msgs.decode(payload).pose.tolist()  # type: ignore[attr-defined]
                if self._last_xy is not None:
                    self.distance_m += math.dist(self._last_xy, (x, y))
                self._last_xy = (x, y)
            elif topic == "sim/contacts":
                self.collisions = max(self.collisions, int(body["events"]))

    def publisher_names(self) -> dict[str, str]:
        """Zenoh source id -> node name, from the topics with one publisher token and one source."""
        sources: dict[str, set[str]] = {}
        for topic, pub in self.gaps.streams:
            sources.setdefault(topic, set()).add(pub)
        names: dict[str, str] = {}
        for topic, ids in sources.items():
            nodes = self.publishers.get(topic, set())
            if len(ids) == 1 and len(nodes) == 1:
                names[next(iter(ids))] = next(iter(nodes))
        return names

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.tokens.undeclare()
            self.sub.undeclare()
            self.session.close()


def count_lines(path: Path, needles: tuple[str, ...]) -> dict[str, int]:
    """Lines of a log file holding each needle, plus "WARNING" and "ERROR" lines."""
    counts = dict.fromkeys((*needles, "WARNING", "ERROR"), 0)
    if not path.exists():
        return counts
    for line in path.read_text(errors="replace").splitlines():
        for key in counts:
            if key in line and (key not in ("WARNING", "ERROR") or line.startswith(key)):
                counts[key] += 1
    return counts


def soak(minutes: float, sample_s: float, progress: bool = True) -> dict[str, Any]:
    """Run the soak; everything measured, as a dict (the JSON result)."""
    transport, ns = private_network()
    opts = ScenarioOptions(world=WORLD, behaviour="wallfollow", laps=LAPS, speed="max", lockstep=False,
                           max_sim_time=math.inf, wall_timeout=minutes * 60.0 + STARTUP_S)
    result: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="soak-logs-") as tmp, open(os.devnull, "w") as quiet:
        runner = ScenarioRunner(opts, transport=transport, namespace=ns, log=quiet)
        logs = {name: Path(tmp) / f"{name}.log" for name in runner.group.nodes}
        for name, cfg in runner.group.nodes.items():
            cfg.log_file = str(logs[name])  # absolute: the supervisor's log_dir does not apply
        outcome: list[ScenarioResult | BaseException] = []

        def run() -> None:
            try:
                outcome.append(runner.run())
            except BaseException as exc:  # reported by the main thread
                outcome.append(exc)

        t_run = time.monotonic()
        thread = threading.Thread(target=run, name="soak-scenario", daemon=True)
        thread.start()
        while not tcp_endpoint_open(transport.connect[0]) and thread.is_alive():
            time.sleep(0.1)
        monitor = Monitor(transport, ns)
        monitor.open()
        try:
            result = _watch(monitor, runner, thread, t_run, minutes, sample_s, logs, progress)
        finally:
            thread.join(60.0)
            monitor.drain()
            monitor.close()
        if not outcome or isinstance(outcome[0], BaseException):
            raise RuntimeError(f"the scenario did not finish: {outcome[0] if outcome else 'hung'}")
        scenario = outcome[0]
        result["scenario"] = {k: scenario.to_json()[k] for k in (
            "outcome", "sim_time_s", "wall_time_s", "path_length_m", "collisions", "min_clearance_m",
            "pose_rmse_m", "sensors", "lockstep")}
        result["log_lines"] = {name: count_lines(path, NODE_DROP_LINES) for name, path in logs.items()}
        # the whole output, shutdown lines included (the samples stop before them)
        result["log_bytes_final"] = {name: path.stat().st_size if path.exists() else 0 for name, path in logs.items()}
        result["laps"] = _laps(logs.get("wallfollow"))
        _judge_loss(result, monitor)
    return result


def _laps(path: Path | None) -> int:
    if path is None or not path.exists():
        return 0
    return sum("lap completed" in line for line in path.read_text(errors="replace").splitlines())


def _watch(monitor: Monitor, runner: ScenarioRunner, thread: threading.Thread, t_run: float, minutes: float,
           sample_s: float, logs: dict[str, Path], progress: bool) -> dict[str, Any]:
    """Sample RSS and log sizes until the scenario ends; the per-minute lines and the samples."""
    me = os.getpid()
    start: float | None = None  # wall (monotonic) when sim time started
    rss: dict[str, list[tuple[float, float]]] = {}  # name -> (s since start, KiB)
    usage: dict[str, list[tuple[float, int, int, float]]] = {}  # name -> (s, threads, fds, CPU s)
    pids: dict[str, set[int]] = {}
    log_series: dict[str, list[tuple[float, int]]] = {}
    rows: list[Minute] = []
    next_sample = next_minute = 0.0
    last_minute_sim, last_minute_wall = 0.0, 0.0
    while thread.is_alive():
        time.sleep(0.1)
        monitor.drain()
        now = time.monotonic()
        if start is None:
            if monitor.sim_time > 0:
                start = now
                # the run lasts `minutes` from here: the runner reads its wall timeout every loop
                runner.opts.wall_timeout = (now - t_run) + minutes * 60.0
                next_sample, next_minute = now, now + 60.0
            continue
        if now >= next_sample and now - start < minutes * 60.0:  # (not while the group shuts down)
            next_sample += sample_s
            t = now - start
            for name, pid in group_processes(me).items():
                u = process_usage(pid)
                if u is not None:
                    rss.setdefault(name, []).append((t, float(u.rss_kib)))
                    usage.setdefault(name, []).append((t, u.threads, u.fds, u.cpu_s))
                    pids.setdefault(name, set()).add(pid)
            for name, path in logs.items():
                log_series.setdefault(name, []).append((t, path.stat().st_size if path.exists() else 0))
        if now >= next_minute:
            next_minute += 60.0
            wall = now - start
            rtf = (monitor.sim_time - last_minute_sim) / max(1e-9, wall - last_minute_wall)
            last_minute_sim, last_minute_wall = monitor.sim_time, wall
            row = Minute(minute=len(rows) + 1, wall_s=round(wall, 1), sim_s=round(monitor.sim_time, 1),
                         rtf=round(rtf, 2), laps=_laps(logs.get("wallfollow")),
                         distance_m=round(monitor.distance_m, 1), collisions=monitor.collisions,
                         lost=monitor.gaps.lost, received=monitor.gaps.received,
                         rss_mib={n: round(s[-1][1] / 1024, 1) for n, s in rss.items()},
                         log_bytes=sum(s[-1][1] for s in log_series.values() if s))
            rows.append(row)
            if progress:
                worst = max(((n, growth(s, BASELINE_S)) for n, s in rss.items() if n != ROUTER),
                            key=lambda kv: _num(kv[1]),
                            default=("-", math.nan))
                print(f"minute {row.minute:>3}/{minutes:g}: sim {row.sim_s:8.1f} s (x{row.rtf:.2f} real time), "
                      f"laps {row.laps}, {row.distance_m:.0f} m, collisions {row.collisions}, "
                      f"lost {row.lost}/{row.received}, RSS growth max {_num(worst[1]):+.1f} % ({worst[0]}), "
                      f"logs {row.log_bytes / 1024:.1f} KiB", flush=True)
    duration = (time.monotonic() - start) if start is not None else 0.0
    return {"rss_kib": rss, "usage": usage, "pids": {n: sorted(p) for n, p in pids.items()}, "log_bytes": log_series,
            "minutes": [asdict(r) for r in rows], "duration_s": round(duration, 1),
            "sim_time_s": round(monitor.sim_time, 2), "distance_m": round(monitor.distance_m, 2),
            "collisions_seen": monitor.collisions}


def _round(v: float, digits: int) -> float | None:
    return round(v, digits) if math.isfinite(v) else None


def _num(v: float) -> float:
    return -math.inf if math.isnan(v) else v


def _judge_loss(result: dict[str, Any], monitor: Monitor) -> None:
    names = monitor.publisher_names()
    result["streams"] = [
        {"topic": topic, "publisher": names.get(pub, pub), "first_seq": s.first, "last_seq": s.last,
         "received": s.received, "lost": s.lost, "gaps": s.gaps, "duplicates": s.duplicates,
         "out_of_order": s.out_of_order}
        for (topic, pub), s in sorted(monitor.gaps.streams.items())]
    result["lost_total"] = monitor.gaps.lost
    result["received_total"] = monitor.gaps.received
    result["undecodable"] = monitor.undecodable
    result["no_source"] = monitor.no_source
    result["topic_publishers"] = {t: sorted(n) for t, n in sorted(monitor.publishers.items())}


def summarise(data: dict[str, Any]) -> dict[str, Any]:
    """Per-node RSS growth, log rates, the run's medians and maxima, and the verdicts."""
    nodes: dict[str, Any] = {}
    for name, series in sorted(data["rss_kib"].items()):
        pts = [(float(t), float(v)) for t, v in series]
        base = next((v for t, v in pts if t >= BASELINE_S), math.nan)
        nodes[name] = {"rss_at_1min_mib": round(base / 1024, 2), "rss_last_mib": round(pts[-1][1] / 1024, 2),
                       "rss_peak_mib": round(max(v for _, v in pts) / 1024, 2),
                       "growth_pct": round(growth(pts, BASELINE_S), 2),
                       "slope_mib_per_h": round(slope_per_hour(pts, BASELINE_S) / 1024, 2),
                       "late_slope_mib_per_h": _round(slope_per_hour(pts, LATE_S) / 1024, 2),
                       "restarted": len(data["pids"].get(name, [])) > 1}
        use = data["usage"][name]
        at1 = next((u for u in use if u[0] >= BASELINE_S), use[-1])
        span = use[-1][0] - at1[0]
        nodes[name].update(threads_at_1min=at1[1], threads_last=use[-1][1], fds_at_1min=at1[2], fds_last=use[-1][2],
                           cpu_pct_after_1min=round(100.0 * (use[-1][3] - at1[3]) / span, 1) if span > 0 else None)
    minutes_run = max(1e-9, data["duration_s"] / 60.0)
    logs: dict[str, Any] = {}
    for name, series in sorted(data["log_bytes"].items()):
        total = data["log_bytes_final"].get(name, series[-1][1] if series else 0)
        sampled = series[-1][1] if series else 0
        after = next((b for t, b in series if t >= BASELINE_S), total)
        span = (series[-1][0] - BASELINE_S) / 60.0 if series and series[-1][0] > BASELINE_S else math.nan
        logs[name] = {"bytes": total, "bytes_per_min": round(total / minutes_run, 1),
                      "bytes_per_min_after_1min": round((sampled - after) / span, 1) if math.isfinite(span) else None,
                      **data["log_lines"].get(name, {})}
    growths = [n["growth_pct"] for name, n in nodes.items() if name != ROUTER and math.isfinite(n["growth_pct"])]
    rtfs = [m["rtf"] for m in data["minutes"]]
    per_min = [b - a for a, b in zip([0] + [m["log_bytes"] for m in data["minutes"]],
                                     [m["log_bytes"] for m in data["minutes"]], strict=False)]
    node_drops = sum(v.get(k, 0) for v in logs.values() for k in NODE_DROP_LINES)
    rss_max = max(growths) if growths else math.nan
    return {
        "nodes": nodes, "logs": logs,
        "rss_growth_median_pct": round(statistics.median(growths), 2) if growths else None,
        "rss_growth_max_pct": round(rss_max, 2) if growths else None,
        "rtf_median": round(statistics.median(rtfs), 2) if rtfs else None,
        "rtf_min": min(rtfs) if rtfs else None, "rtf_max": max(rtfs) if rtfs else None,
        "log_bytes_per_min_median": statistics.median(per_min) if per_min else None,
        "log_bytes_per_min_max": max(per_min) if per_min else None,
        "node_reported_drops": node_drops,
        "rss_met": bool(growths) and rss_max < RSS_TARGET_PCT,
        "loss_met": data["lost_total"] <= LOST_TARGET and node_drops == 0,
    }


def write(data: dict[str, Any], out: str, command: str) -> list[str]:
    """benchmarks/results/<out>.json and .md; the markdown lines."""
    s = data["summary"]
    sc = data["scenario"]
    lines = [
        "# Soak (issue 18, part 5)", "",
        f"Run {data['started']} by `{command}`: `omnizen scenario {WORLD} --behaviour wallfollow --free-run "
        f"--speed max` through processes (configs/wallfollow.toml: {', '.join(sorted(data['rss_kib']))}), "
        f"lapping the room by the right hand at the wall follower's full speed (0.3 m/s) for "
        f"{data['duration_s'] / 60:.1f} min of wall time. Sensors: {' + '.join(sc['sensors'])} (no GPS, no compass). "
        f"Load average at the start {data['load_at_start']:.1f}, at the end {data['load_at_end']:.1f} (2 cores, "
        "shared).", "",
        "## Verdict", "",
        "| target | measured | |", "| --- | --- | --- |",
        f"| RSS growth after the first minute < {RSS_TARGET_PCT:g} % (every node) | max {s['rss_growth_max_pct']} %, "
        f"median {s['rss_growth_median_pct']} % | {'met' if s['rss_met'] else 'MISSED'} |",
        f"| 0 messages lost on reliable topics | {data['lost_total']} of {data['received_total']} seen lost "
        f"(seq gaps); {s['node_reported_drops']} drops reported by nodes | {'met' if s['loss_met'] else 'MISSED'} |",
        "",
        "## The run", "",
        f"- sim time {data['sim_time_s']:.0f} s in {data['duration_s']:.0f} s wall: real-time factor per minute median "
        f"{s['rtf_median']}, min {s['rtf_min']}, max {s['rtf_max']}",
        f"- {data['laps']} laps, {sc['path_length_m']:.0f} m travelled (truth), {sc['collisions']} collisions, "
        f"min clearance {sc['min_clearance_m']} m, pose RMSE (fusion, odometry only) {sc['pose_rmse_m']} m",
        f"- scenario outcome `{sc['outcome']}` (the run is ended by the wall timeout)",
        "",
        "## Memory (VmRSS, sampled every "
        f"{data['sample_s']:g} s; growth = last sample vs the sample at {BASELINE_S:g} s)", "",
        "| process | at 1 min MiB | last MiB | peak MiB | growth % | trend MiB/h | trend from 10 min MiB/h | "
        "threads | open fds | CPU % | restarted |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, n in s["nodes"].items():
        lines.append(f"| {name} | {n['rss_at_1min_mib']} | {n['rss_last_mib']} | {n['rss_peak_mib']} | "
                     f"{n['growth_pct']:+.2f} | {n['slope_mib_per_h']:+.2f} | "
                     f"{'-' if n['late_slope_mib_per_h'] is None else format(n['late_slope_mib_per_h'], '+.2f')} | "
                     f"{n['threads_at_1min']} → "
                     f"{n['threads_last']} | {n['fds_at_1min']} → {n['fds_last']} | {n['cpu_pct_after_1min']} | "
                     f"{'yes' if n['restarted'] else 'no'} |")
    lines += ["", "Trend: least-squares slope of the samples after 1 min, and after 10 min. Threads and open file "
              "descriptors at 1 min → at the end; CPU % of one core after the first minute. "
              "The router is shown, not judged: it is Zenoh's, not a node.", "",
              "## Messages (every topic of the namespace, seen by the benchmark's observer session)", "",
              "| topic | publisher | received | first seq | lost | gaps | dup | out of order |",
              "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for st in data["streams"]:
        lines.append(f"| {st['topic']} | {st['publisher']} | {st['received']} | {st['first_seq']} | {st['lost']} | "
                     f"{st['gaps']} | {st['duplicates']} | {st['out_of_order']} |")
    lines += ["", f"Undecodable payloads: {data['undecodable']}; samples without a source id: {data['no_source']}.",
              "", "## Logs (each node's output, teed by the supervisor)", "",
              "| node | bytes (whole run) | bytes/min | bytes/min after 1 min | WARNING lines | ERROR lines | "
              "dropped invalid | callback failed |", "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for name, lg in s["logs"].items():
        lines.append(f"| {name} | {lg['bytes']} | {lg['bytes_per_min']} | {lg['bytes_per_min_after_1min']} | "
                     f"{lg['WARNING']} | {lg['ERROR']} | {lg[NODE_DROP_LINES[0]]} | {lg[NODE_DROP_LINES[1]]} |")
    lines += ["", f"All nodes: median {s['log_bytes_per_min_median']} bytes/min, max {s['log_bytes_per_min_max']} "
              "(per wall minute).", "", "## Per minute", "",
              "| minute | sim s | × real time | laps | distance m | collisions | lost | RSS MiB (" +
              ", ".join(sorted(data["rss_kib"])) + ") | log bytes so far |",
              "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for m in data["minutes"]:
        rss = ", ".join(str(m["rss_mib"].get(n, "-")) for n in sorted(data["rss_kib"]))
        lines.append(f"| {m['minute']} | {m['sim_s']} | {m['rtf']} | {m['laps']} | {m['distance_m']} | "
                     f"{m['collisions']} | {m['lost']} | {rss} | {m['log_bytes']} |")
    lines.append("")
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"{out}.json").write_text(json.dumps(data, indent=1, default=_json_default))
    (RESULTS / f"{out}.md").write_text("\n".join(lines))
    return lines


def _json_default(v: Any) -> Any:
    if isinstance(v, set):
        return sorted(v)
    raise TypeError(type(v).__name__)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--minutes", type=float, default=30.0, help="wall minutes of lapping (default %(default)g)")
    p.add_argument("--sample-s", type=float, default=10.0, help="RSS and log-size sampling period (default %(default)g)")
    p.add_argument("--out", default="soak", help="results name: benchmarks/results/OUT.md and OUT.json")
    args = p.parse_args(argv)
    started = time.strftime("%Y-%m-%d %H:%M")
    load0 = os.getloadavg()[0]
    data = soak(args.minutes, args.sample_s)
    data.update(started=started, minutes_asked=args.minutes, sample_s=args.sample_s, load_at_start=load0,
                load_at_end=os.getloadavg()[0], world=WORLD)
    data["summary"] = summary = summarise(data)
    command = "benchmarks/bench_soak.py" + (f" --minutes {args.minutes:g}" if args.minutes != 30 else "")
    lines = write(data, args.out, command)
    print("\n".join(lines[:14]))
    return 0 if summary["rss_met"] and summary["loss_met"] else 1


if __name__ == "__main__":
    sys.exit(main())
