"""Node-to-node transport: omnizen vs raw Zenoh vs Cyclone DDS (Python), two processes.

For each payload (3-float Twist, 360-float LaserScan, 200x200 OccupancyGrid with map-like
cells and with uniformly random cells), and each system:

* latency: this process pings, an echo process answers; one-way = round trip / 2, paced at
  one ping per `--period` (1 ms), one ping in flight, `--samples` after `--warmup`. The
  systems take turns every `--chunk` pings (50 ms), so that the load of a shared machine,
  which drifts over seconds, hits all of them alike. The round trip is timed from just
  before the send to the pong callback.
* throughput: this process sends as fast as it can for `--flood` seconds with lossless
  settings (reliable, blocking congestion control / KEEP_ALL); the echo process counts
  what it receives; rate = received messages / time from first to last arrival. The
  systems take turns run by run; the median run is reported.

Systems:
  omnizen  `Node` typed publishers/subscribers: encode + validation on publish, decode +
           validation on the Zenoh thread, then the node's executor runs the callback (on
           that thread when the executor is idle, else queued). The echo republishes the
           decoded message, so a round trip encodes and decodes twice.
  omnizen_tls  the same nodes as `omnizen run --secure`: mutual TLS and the access control,
           through a second router of its own (keys made by `omnizen keys init` in a
           temporary folder; both ends use the robot identity).
  zenoh    raw `put` / callback subscriber with the same msgpack bytes (plus an 8-byte ping id);
           the callbacks copy the payload out (`to_bytes()`) as any reader must.
  dds      Cyclone DDS Python with equivalent IDL structs (fixed arrays: `array[float32, 360]`;
           the grid's int8 cells as `array[uint8, 40000]`, the one byte type that maps to
           Python `bytes`); listener callbacks; peers on 127.0.0.1, no multicast.

All Zenoh sessions use omnizen's TransportConfig (private router on a free loopback port,
multicast scouting off) and one JSON5 file that makes the `**/flood` keys blocking.

    .venv/bin/python benchmarks/bench_transport.py [--samples 2000] [--flood 1.0] [--quick]

Writes benchmarks/results/transport.md and transport.json.
"""

# No `from __future__ import annotations`: Cyclone DDS resolves the IDL annotations at run time.

import argparse
import contextlib
import json
import os
import platform
import random
import signal
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.keys import ROBOT, init_keys
from omnizen.stack.runtime.lifecycle import StopFlag
from omnizen.stack.runtime.node import Node
from omnizen.stack.runtime.security import Security
from omnizen.stack.runtime.supervisor import dies_with_this_process
from omnizen.stack.runtime.transport import (
    TransportConfig,
    free_tcp_port,
    open_session,
    tcp_endpoint_open,
)

try:
    from cyclonedds import idl as dds_idl  # optional: the `bench` extra
    from cyclonedds.idl.types import array, float32, float64, uint8, uint32
except ImportError:  # pragma: no cover - reported in the results instead
    dds_idl = None

RESULTS = Path(__file__).resolve().parent / "results"
SYSTEMS = ("omnizen", "omnizen_tls", "zenoh", "dds")
OMNIZEN_SYSTEMS = ("omnizen", "omnizen_tls")  # the same Node classes, plain and over mutual TLS
GRID_SIDE = 200
SCAN_BEAMS = 360


# --------------------------------------------------------------------------- payloads
def map_like_cells(side: int = GRID_SIDE) -> np.ndarray:
    """A plausible SLAM map: unknown outside, free rooms, 1-cell walls, a few obstacles."""
    cells = np.full((side, side), -1, np.int8)
    cells[20:180, 20:180] = 0
    cells[20, 20:180] = cells[179, 20:180] = cells[20:180, 20] = cells[20:180, 179] = 100
    cells[100, 20:140] = 100
    cells[40:70, 130:135] = 100
    return cells


@dataclass
class Case:
    key: str
    label: str
    msg: msgs.Message


def make_cases() -> list[Case]:
    rng = np.random.default_rng(7)
    twist = msgs.Twist(vx=0.25, vy=-0.1, wz=0.5)
    twist.header.frame = "base_link"
    scan = msgs.LaserScan(angle_min=-np.pi, angle_increment=2 * np.pi / SCAN_BEAMS, range_min=0.12,
                          range_max=8.0, ranges=rng.uniform(0.2, 8.0, SCAN_BEAMS).astype(np.float32))
    scan.header.frame = "laser"
    grid = msgs.OccupancyGrid(resolution=0.05, origin=[-5.0, -5.0, 0.0], data=map_like_cells())
    grid.header.frame = "map"
    rgrid = msgs.OccupancyGrid(resolution=0.05, origin=[-5.0, -5.0, 0.0],
                               data=rng.integers(-1, 101, (GRID_SIDE, GRID_SIDE)).astype(np.int8))
    rgrid.header.frame = "map"
    return [
        Case("twist", "3-float command (Twist)", twist),
        Case("scan", "360-float scan (LaserScan)", scan),
        Case("grid", "200x200 grid, map-like cells", grid),
        Case("grid_random", "200x200 grid, random cells", rgrid),
    ]


# --------------------------------------------------------------------------- DDS types
if dds_idl is not None:

    @dataclass
    class DdsHeader(dds_idl.IdlStruct, typename="omnizen_bench.Header"):
        stamp: float64
        seq: uint32
        frame: str

    @dataclass
    class DdsTwist(dds_idl.IdlStruct, typename="omnizen_bench.Twist"):
        header: DdsHeader
        vx: float64
        vy: float64
        wz: float64

    @dataclass
    class DdsScan(dds_idl.IdlStruct, typename="omnizen_bench.LaserScan"):
        header: DdsHeader
        angle_min: float64
        angle_increment: float64
        range_min: float64
        range_max: float64
        ranges: array[float32, SCAN_BEAMS]

    @dataclass
    class DdsGrid(dds_idl.IdlStruct, typename="omnizen_bench.OccupancyGrid"):
        header: DdsHeader
        resolution: float64
        origin: array[float64, 3]
        width: uint32
        height: uint32
        data: array[uint8, GRID_SIDE * GRID_SIDE]


def dds_sample(msg: msgs.Message) -> Any:
    """The DDS struct carrying the same content as an omnizen message."""
    h = DdsHeader(msg.header.stamp, msg.header.seq, msg.header.frame)
    if isinstance(msg, msgs.Twist):
        return DdsTwist(h, msg.vx, msg.vy, msg.wz)
    if isinstance(msg, msgs.LaserScan):
        return DdsScan(h, msg.angle_min, msg.angle_increment, msg.range_min, msg.range_max,
                       msg.ranges.tolist())
    assert isinstance(msg, msgs.OccupancyGrid)
    return DdsGrid(h, msg.resolution, msg.origin.tolist(), msg.data.shape[1], msg.data.shape[0],
                   msg.data.tobytes())


def dds_config(domain: int) -> str:
    """Cyclone XML: loopback only, unicast discovery to 127.0.0.1, no multicast."""
    return (
        f'<CycloneDDS><Domain Id="{domain}"><General><Interfaces>'
        '<NetworkInterface address="127.0.0.1" multicast="false"/></Interfaces>'
        "<AllowMulticast>false</AllowMulticast></General><Discovery>"
        "<ParticipantIndex>auto</ParticipantIndex><MaxAutoParticipantIndex>16</MaxAutoParticipantIndex>"
        '<Peers><Peer Address="127.0.0.1"/></Peers></Discovery>'
        # The default initial writer-history limit (30 kB) is below one 40 KB grid: a write then
        # blocks for acks, and an echo writing from its listener (on the receive thread that
        # would process those acks) stalls for the 1 s max_blocking_time.
        "<Internal><Watermarks><WhcHighInit>1MB</WhcHighInit><WhcHigh>2MB</WhcHigh></Watermarks>"
        "</Internal></Domain></CycloneDDS>"
    )


class DdsEndpoints:
    """One participant with, per case, writers/readers on ping, pong and flood topics."""

    def __init__(self, domain: int, cases: list[Case]) -> None:
        from cyclonedds.core import Policy, Qos
        from cyclonedds.domain import DomainParticipant
        from cyclonedds.util import duration

        self.participant = DomainParticipant(domain)
        self.qos = Qos(Policy.Reliability.Reliable(duration(seconds=1)), Policy.History.KeepAll)
        self.types = {c.key: type(dds_sample(c.msg)) for c in cases}

    def writer(self, case: str, topic: str) -> Any:
        from cyclonedds.pub import DataWriter
        from cyclonedds.topic import Topic

        return DataWriter(self.participant, Topic(self.participant, f"{case}_{topic}", self.types[case],
                                                  qos=self.qos), qos=self.qos)

    def reader(self, case: str, topic: str, on_sample: Callable[[Any], None]) -> Any:
        from cyclonedds.core import Listener
        from cyclonedds.sub import DataReader
        from cyclonedds.topic import Topic

        kind = self.types[case]

        def on_data_available(reader: Any) -> None:
            for s in reader.take(N=256):
                if isinstance(s, kind):  # not an InvalidSample (instance state change)
                    on_sample(s)

        return DataReader(self.participant, Topic(self.participant, f"{case}_{topic}", self.types[case],
                                                  qos=self.qos),
                          qos=self.qos, listener=Listener(on_data_available=on_data_available))


# --------------------------------------------------------------------------- echo process
class Counter:
    """Arrivals on one flood topic (updated from one callback thread at a time)."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.n, self.first, self.last = 0, 0.0, 0.0

    def hit(self, *_: Any) -> None:
        t = time.perf_counter()
        if self.n == 0:
            self.first = t
        self.last, self.n = t, self.n + 1

    def report(self, quiet: float = 0.3, limit: float = 20.0) -> dict[str, float]:
        """Wait until nothing arrived for `quiet` s (queues drained), then report."""
        start = time.perf_counter()
        while time.perf_counter() - start < limit:
            now = time.perf_counter()
            if (self.n == 0 and now - start > 3 * quiet) or (self.n and now - self.last > quiet):
                break
            time.sleep(0.05)
        return {"received": self.n, "span_s": self.last - self.first}


class EchoNode(Node):
    """omnizen echo: republishes each ping on pong (keeping the ping's stamp); counts floods."""

    def __init__(self, name: str = "bench_echo", **kw: Any) -> None:
        super().__init__(name, **kw)
        self.counters: dict[str, Counter] = {}
        for case in make_cases():
            kind = type(case.msg)
            pong = self.publisher(f"bench/{case.key}/pong", kind, latched=False)
            self.subscribe(f"bench/{case.key}/ping",
                           lambda m, pong=pong: pong.publish(m, stamp=m.header.stamp), kind, latched=False)
            counter = self.counters[case.key] = Counter()
            self.subscribe(f"bench/{case.key}/flood", counter.hit, kind, latched=False)


def echo_main(system: str, ns: str, domain: int) -> int:
    """Child process: serve pings and count floods until stdin closes or SIGTERM/SIGINT."""
    stop = StopFlag()
    counters: dict[str, Counter] = {c.key: Counter() for c in make_cases()}
    keep: list[Any] = []  # DDS entities live as long as their Python objects
    node: EchoNode | None = None
    session: zenoh.Session | None = None
    if system in OMNIZEN_SYSTEMS:
        node = EchoNode(ns=ns)  # its transport (plain or TLS) comes from the environment
        counters = node.counters
    elif system == "zenoh":
        session = open_session(TransportConfig.from_env().zenoh_config())
        for key, counter in counters.items():
            pong = session.declare_publisher(f"{ns}/raw/{key}/pong")
            session.declare_subscriber(f"{ns}/raw/{key}/ping", lambda s, p=pong: p.put(s.payload.to_bytes()))
            session.declare_subscriber(f"{ns}/raw/{key}/flood", lambda s, c=counter: c.hit(s.payload.to_bytes()))
    else:
        dds = DdsEndpoints(domain, make_cases())
        keep.append(dds)
        for key, counter in counters.items():
            pong = dds.writer(key, "pong")
            keep += [pong, dds.reader(key, "ping", pong.write), dds.reader(key, "flood", counter.hit)]

    def on_signal(*_: Any) -> None:
        stop.set()
        if node is not None:
            node.request_shutdown()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)

    def commands() -> None:
        for line in sys.stdin:
            verb, _, key = line.strip().partition(" ")
            if verb == "reset":
                counters[key].reset()
                reply: dict[str, Any] = {"ok": True}
            elif verb == "report":
                reply = counters[key].report()
            else:
                reply = {"error": f"unknown command {verb!r}"}
            print(json.dumps(reply), flush=True)
        on_signal()  # stdin closed: the parent is gone or done

    threading.Thread(target=commands, daemon=True).start()
    print(json.dumps({"ready": system}), flush=True)
    try:
        if node is not None:
            node.spin()
        else:
            stop.wait()
    finally:
        if node is not None:
            node.close()
        if session is not None:
            session.close()
        keep.clear()
    return 0


# --------------------------------------------------------------------------- ping side
class Client:
    """The measuring side of one system: ping with an id, note when that id comes back."""

    name = ""

    def __init__(self, cases: list[Case]) -> None:
        self.cases = {c.key: c for c in cases}
        self.event = threading.Event()
        self.expect = -1
        self.t_recv = 0.0

    def arrived(self, ident: int) -> None:
        t = time.perf_counter()
        if ident == self.expect:
            self.t_recv = t
            self.event.set()

    def ping(self, key: str, ident: int) -> None:
        raise NotImplementedError

    def flood_sender(self, key: str) -> Callable[[], None]:
        """A zero-argument function that sends one flood message."""
        raise NotImplementedError

    def close(self) -> None:
        pass


class OmnizenClient(Client):
    name = "omnizen"

    def __init__(self, cases: list[Case], ns: str, transport: TransportConfig | None = None,
                 name: str = "omnizen") -> None:
        super().__init__(cases)
        self.name = name
        self.node = Node("bench_ping", ns=ns, transport=transport)
        self.pubs: dict[str, Any] = {}
        self.floods: dict[str, Any] = {}
        for c in cases:
            kind = type(c.msg)
            self.pubs[c.key] = self.node.publisher(f"bench/{c.key}/ping", kind, latched=False)
            self.floods[c.key] = self.node.publisher(f"bench/{c.key}/flood", kind, latched=False)
            self.node.subscribe(f"bench/{c.key}/pong", lambda m: self.arrived(int(m.header.stamp)), kind,
                                latched=False)
        self.thread = threading.Thread(target=self.node.spin, daemon=True)
        self.thread.start()

    def ping(self, key: str, ident: int) -> None:
        self.pubs[key].publish(self.cases[key].msg, stamp=float(ident))

    def flood_sender(self, key: str) -> Callable[[], None]:
        pub, msg = self.floods[key], self.cases[key].msg
        return lambda: pub.publish(msg)

    def close(self) -> None:
        self.node.request_shutdown()
        self.thread.join(5)
        self.node.close()


class ZenohClient(Client):
    name = "zenoh"

    def __init__(self, cases: list[Case], ns: str) -> None:
        super().__init__(cases)
        self.session = open_session(TransportConfig.from_env().zenoh_config())
        self.payloads = {c.key: c.msg.encode() for c in cases}
        self.pubs = {c.key: self.session.declare_publisher(f"{ns}/raw/{c.key}/ping") for c in cases}
        self.floods = {c.key: self.session.declare_publisher(f"{ns}/raw/{c.key}/flood") for c in cases}
        for c in cases:
            self.session.declare_subscriber(
                f"{ns}/raw/{c.key}/pong", lambda s: self.arrived(int.from_bytes(s.payload.to_bytes()[:8], "little")))

    def ping(self, key: str, ident: int) -> None:
        self.pubs[key].put(ident.to_bytes(8, "little") + self.payloads[key])

    def flood_sender(self, key: str) -> Callable[[], None]:
        pub, payload = self.floods[key], self.payloads[key]
        return lambda: pub.put(payload)

    def close(self) -> None:
        self.session.close()


class DdsClient(Client):
    name = "dds"

    def __init__(self, cases: list[Case], domain: int) -> None:
        super().__init__(cases)
        self.dds = DdsEndpoints(domain, cases)
        self.samples = {c.key: dds_sample(c.msg) for c in cases}
        self.pubs = {c.key: self.dds.writer(c.key, "ping") for c in cases}
        self.floods = {c.key: self.dds.writer(c.key, "flood") for c in cases}
        self.readers = [self.dds.reader(c.key, "pong", lambda s: self.arrived(s.header.seq)) for c in cases]

    def ping(self, key: str, ident: int) -> None:
        sample = self.samples[key]
        sample.header.seq = ident
        self.pubs[key].write(sample)

    def flood_sender(self, key: str) -> Callable[[], None]:
        writer, sample = self.floods[key], self.samples[key]
        return lambda: writer.write(sample)

    def close(self) -> None:
        self.readers.clear()
        self.pubs.clear()
        self.floods.clear()


def pings(client: Client, key: str, count: int, period: float, first_id: int,
          timeout: float = 0.2, give_up_after: int = 20) -> tuple[list[float], int]:
    """`count` paced pings, one in flight; returns (round trips in s, lost)."""
    rtts: list[float] = []
    lost = streak = 0
    next_t = time.perf_counter()
    for i in range(first_id, first_id + count):
        delay = next_t - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        client.event.clear()
        client.expect = i
        t0 = time.perf_counter()
        client.ping(key, i)
        if client.event.wait(timeout):
            rtts.append(client.t_recv - t0)
            streak = 0
        else:
            lost += 1
            streak += 1
            if streak >= give_up_after:
                lost += first_id + count - 1 - i
                break
        next_t = max(next_t + period, time.perf_counter())  # skip missed slots, no bursts
    return rtts, lost


def wait_for_route(client: Client, key: str, timeout: float = 20.0) -> bool:
    """Ping until the first echo returns (discovery done)."""
    deadline = time.monotonic() + timeout
    ident = 10**9
    while time.monotonic() < deadline:
        ident += 1
        rtts, _ = pings(client, key, 1, 0.0, ident, timeout=0.2)
        if rtts:
            return True
    return False


class Echo:
    """A running echo child, driven over its stdin/stdout."""

    def __init__(self, system: str, ns: str, domain: int, env: dict[str, str]) -> None:
        self.system = system
        self.proc = subprocess.Popen(
            [sys.executable, __file__, "--echo", system, "--ns", ns, "--domain", str(domain)],
            env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1,
            preexec_fn=dies_with_this_process(),
        )

    def reply(self, timeout: float = 30.0) -> dict[str, Any]:
        assert self.proc.stdout is not None
        box: list[str] = []
        reader = threading.Thread(target=lambda: box.append(self.proc.stdout.readline()), daemon=True)  # type: ignore[union-attr]
        reader.start()
        reader.join(timeout)
        if not box or not box[0]:
            raise RuntimeError(f"echo '{self.system}' did not answer (exit code {self.proc.poll()})")
        return dict(json.loads(box[0]))

    def command(self, text: str, timeout: float = 30.0) -> dict[str, Any]:
        assert self.proc.stdin is not None
        self.proc.stdin.write(text + "\n")
        self.proc.stdin.flush()
        return self.reply(timeout)

    def stop(self) -> None:
        with contextlib.suppress(Exception):
            assert self.proc.stdin is not None
            self.proc.stdin.close()  # the child shuts down cleanly on EOF
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


@dataclass
class Network:
    ns: str
    domain: int
    echoes: dict[str, "Echo"]
    tls: TransportConfig | None  # omnizen_tls's transport, when that system runs


def start_router(endpoint: str, env: dict[str, str], *extra: str) -> subprocess.Popen[bytes]:
    router = subprocess.Popen([sys.executable, "-m", "omnizen.stack.runtime.router", "--listen", endpoint, *extra],
                              env=env, stderr=subprocess.DEVNULL, preexec_fn=dies_with_this_process())
    deadline = time.monotonic() + 20
    while not tcp_endpoint_open(endpoint):
        if time.monotonic() > deadline or router.poll() is not None:
            router.kill()
            raise RuntimeError(f"router on {endpoint} did not start")
        time.sleep(0.1)
    return router


@contextlib.contextmanager
def network(systems: list[str]) -> Iterator[Network]:
    """A private router (and one over mutual TLS for omnizen_tls), a namespace, a DDS domain,
    and one echo child per system."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    ns = f"bench{uuid.uuid4().hex[:8]}"
    domain = random.randint(100, 200)  # keeps our DDS ports away from anyone else's domain 0
    routers: list[subprocess.Popen[bytes]] = []
    echoes: dict[str, Echo] = {}
    with tempfile.TemporaryDirectory() as tmp:
        cfg = Path(tmp) / "zenoh.json5"
        # Lossless floods: the publisher blocks instead of dropping when queues fill.
        cfg.write_text(json.dumps({"qos": {"publication": [
            {"key_exprs": [f"{ns}/**/flood"], "config": {"congestion_control": "block"}}]}}))
        transport = TransportConfig(connect=[endpoint], config_file=str(cfg))
        env = {**os.environ, **transport.to_env(), "CYCLONEDDS_URI": dds_config(domain)}
        os.environ.update(env)  # this process's sessions join the same way
        tls: TransportConfig | None = None
        try:
            routers.append(start_router(endpoint, env))
            if "omnizen_tls" in systems:
                keys = init_keys(Path(tmp) / "keys")
                tls_endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"  # tls/ once secured
                tls = TransportConfig(connect=[tls_endpoint], config_file=str(cfg),
                                      security=Security.load(keys.folder, ROBOT, ns))
                routers.append(start_router(tls_endpoint, env, "--secure", str(keys.folder), "--ns", ns))
            for system in systems:
                echo_env = {**env, **tls.to_env()} if system == "omnizen_tls" and tls else env
                echoes[system] = Echo(system, ns, domain, echo_env)
            for echo in echoes.values():
                echo.reply()
            yield Network(ns, domain, echoes, tls)
        finally:
            for echo in echoes.values():
                echo.stop()
            for router in routers:
                router.send_signal(signal.SIGINT)
                try:
                    router.wait(10)
                except subprocess.TimeoutExpired:
                    router.kill()
                    router.wait()


# --------------------------------------------------------------------------- measurement
def percentile_us(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values) * 1e6, q)) if values else float("nan")


def codec_costs(cases: list[Case], n: int = 300, idle_n: int = 150) -> dict[str, dict[str, float]]:
    """Median in-process msgpack encode/decode cost per message, µs: back to back, and the
    decode's CPU time when it follows 1 ms of sleep (as each paced ping's does)."""
    out = {}
    for c in cases:
        raw = c.msg.encode()
        kind = type(c.msg)
        enc, dec, idle = [], [], []
        for _ in range(n):
            t0 = time.perf_counter()
            c.msg.encode()
            t1 = time.perf_counter()
            kind.decode(raw)
            t2 = time.perf_counter()
            enc.append(t1 - t0)
            dec.append(t2 - t1)
        for _ in range(idle_n):
            time.sleep(0.001)
            c0 = time.thread_time()
            kind.decode(raw)
            idle.append(time.thread_time() - c0)
        out[c.key] = {"encode_us": float(np.median(enc) * 1e6), "decode_us": float(np.median(dec) * 1e6),
                      "decode_after_idle_cpu_us": float(np.median(idle) * 1e6)}
    return out


def payload_sizes(cases: list[Case], have_dds: bool) -> dict[str, dict[str, int]]:
    out = {}
    for c in cases:
        sizes = {"omnizen": len(c.msg.encode()), "zenoh": len(c.msg.encode()) + 8}
        if have_dds:
            sizes["dds"] = len(dds_sample(c.msg).serialize())
        out[c.key] = sizes
    return out


def measure_latency(clients: list[Client], cases: list[Case], args: argparse.Namespace,
                    deadline: float) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    per_round = max(1, min(args.chunk, args.samples))
    rounds = -(-args.samples // per_round)
    next_id = 0
    for case in cases:
        rtts: dict[str, list[float]] = {c.name: [] for c in clients}
        lost = dict.fromkeys(rtts, 0)
        for client in clients:
            if not wait_for_route(client, case.key):
                raise RuntimeError(f"{client.name}: no echo on {case.key}")
            pings(client, case.key, args.warmup, args.period, next_id)
            next_id += args.warmup
        for r in range(rounds):
            if time.monotonic() > deadline:
                print("  time budget reached: fewer samples", flush=True)
                break
            order = clients[r % len(clients):] + clients[:r % len(clients)]
            for client in order:
                got, missing = pings(client, case.key, per_round, args.period, next_id)
                next_id += per_round
                rtts[client.name] += got
                lost[client.name] += missing
        out[case.key] = {
            name: {"samples": len(v), "lost": lost[name], "p50_us": percentile_us(v, 50) / 2,
                   "p90_us": percentile_us(v, 90) / 2, "p99_us": percentile_us(v, 99) / 2}
            for name, v in rtts.items()
        }
        print(f"  latency {case.key:12s} " + "  ".join(
            f"{n} {m['p50_us']:.0f}/{m['p99_us']:.0f} µs" for n, m in out[case.key].items()), flush=True)
    return out


def measure_throughput(clients: list[Client], echoes: dict[str, Echo], cases: list[Case],
                       args: argparse.Namespace, deadline: float) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for case in cases:
        out[case.key] = {}
        runs: dict[str, list[dict[str, float]]] = {c.name: [] for c in clients}
        for r in range(args.flood_runs):
            if time.monotonic() > deadline and r:
                break
            for client in clients[r % len(clients):] + clients[:r % len(clients)]:
                echoes[client.name].command(f"reset {case.key}")
                send = client.flood_sender(case.key)
                sent = 0
                t0 = time.perf_counter()
                end = t0 + args.flood
                try:
                    while time.perf_counter() < end:
                        send()
                        sent += 1
                except Exception as exc:  # e.g. a DDS write timing out: report, don't abort the run
                    print(f"  {client.name} {case.key}: send failed after {sent}: {exc}", flush=True)
                send_s = time.perf_counter() - t0
                got = echoes[client.name].command(f"report {case.key}")
                received, span = int(got["received"]), float(got["span_s"])
                runs[client.name].append({
                    "sent": sent, "received": received, "send_rate": sent / send_s,
                    "recv_rate": (received - 1) / span if received > 1 and span > 0 else 0.0})
        for name, done in runs.items():
            mid = sorted(done, key=lambda r: r["recv_rate"])[len(done) // 2]  # the median run
            out[case.key][name] = {**mid, "loss": 1 - mid["received"] / mid["sent"], "runs": len(done),
                                   "all_recv_rates": [round(r["recv_rate"]) for r in done]}
        print(f"  throughput {case.key:12s} " + "  ".join(
            f"{n} {m['recv_rate']:.0f}/s (loss {m['loss']:.1%})" for n, m in out[case.key].items()), flush=True)
    return out


def ratios(lat: dict[str, Any], thr: dict[str, Any]) -> dict[str, dict[str, float]]:
    out = {}
    for key in lat:
        r: dict[str, float] = {}
        out[key] = r
        if "omnizen" not in lat[key]:
            continue
        o = lat[key]["omnizen"]["p50_us"]
        if "omnizen_tls" in lat[key]:
            r["p50_tls_over_omnizen"] = lat[key]["omnizen_tls"]["p50_us"] / o
            plain_rate = thr.get(key, {}).get("omnizen", {}).get("recv_rate", 0.0)
            if plain_rate:
                r["throughput_tls_over_omnizen"] = thr[key]["omnizen_tls"]["recv_rate"] / plain_rate
        if "zenoh" in lat[key]:
            r["p50_omnizen_over_zenoh"] = o / lat[key]["zenoh"]["p50_us"]
        if "dds" in lat[key]:
            r["p50_omnizen_over_dds"] = o / lat[key]["dds"]["p50_us"]
            dds_rate = thr.get(key, {}).get("dds", {}).get("recv_rate", 0.0)
            if dds_rate:
                r["throughput_omnizen_over_dds"] = thr[key]["omnizen"]["recv_rate"] / dds_rate
    return out


def targets(cases: list[Case], rat: dict[str, dict[str, float]]) -> list[dict[str, Any]]:
    """The issue's targets, checked against this run's ratios."""
    rows = []
    for c in cases:
        r = rat[c.key]
        big = c.key.startswith("grid")
        checks = [("p50 <= 1.3x raw zenoh", "p50_omnizen_over_zenoh", 1.3)]
        checks.append(("p50 <= 0.5x Cyclone DDS", "p50_omnizen_over_dds", 0.5) if big
                      else ("p50 <= Cyclone DDS", "p50_omnizen_over_dds", 1.0))
        for label, name, limit in checks:
            if name in r:
                rows.append({"payload": c.key, "target": label, "ratio": r[name], "met": r[name] <= limit})
        if "throughput_omnizen_over_dds" in r:
            v = r["throughput_omnizen_over_dds"]
            rows.append({"payload": c.key, "target": "throughput >= 5x Cyclone DDS", "ratio": v, "met": v >= 5})
    return rows


# --------------------------------------------------------------------------- CPU idle state
CPU_DMA_LATENCY = Path("/dev/cpu_dma_latency")


def cpu_idle_state(latency_request_us: int | None) -> dict[str, Any]:
    """How idle CPUs sleep: on this VM an idle vCPU halts at once, and code run after it wakes
    is several times slower (docs/performance.md, "The idle vCPU")."""

    def read(path: str) -> str | None:
        with contextlib.suppress(OSError):
            return Path(path).read_text().strip()
        return None

    return {
        "driver": read("/sys/devices/system/cpu/cpuidle/current_driver"),
        "states": [read(str(d / "name")) for d in sorted(Path("/sys/devices/system/cpu/cpu0/cpuidle").glob("state*"))],
        "guest_halt_poll_ns": read("/sys/module/haltpoll/parameters/guest_halt_poll_ns"),
        "latency_request_us": latency_request_us,
    }


def idle_text(idle: dict[str, Any]) -> str:
    states = "/".join(s for s in idle["states"] if s) or "unknown"
    text = f"cpuidle driver {idle['driver'] or 'unknown'} (states {states}"
    if idle["guest_halt_poll_ns"] is not None:
        text += f", guest_halt_poll_ns {idle['guest_halt_poll_ns']}"
    text += ")"
    if idle["latency_request_us"] is None:
        return text + ", no CPU latency request: idle vCPUs halt"
    return text + f", CPU wake-up latency held at {idle['latency_request_us']} µs (/dev/cpu_dma_latency)"


@contextlib.contextmanager
def cpu_latency_request(us: int | None) -> Iterator[None]:
    """Hold a PM QoS CPU latency limit for the run (0: idle CPUs poll instead of halting).

    What `cyclictest` and tuned's latency-performance profile do; it needs root, and it
    costs the host a busy vCPU while it is held. Released when the file closes.
    """
    if us is None:
        yield
        return
    try:
        fd = os.open(CPU_DMA_LATENCY, os.O_WRONLY)
    except OSError as exc:
        raise SystemExit(f"--cpu-latency-us needs write access to {CPU_DMA_LATENCY}: {exc}") from None
    try:
        os.write(fd, int(us).to_bytes(4, sys.byteorder, signed=True))
        yield
    finally:
        os.close(fd)


# --------------------------------------------------------------------------- report
def versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for pkg in ("eclipse-zenoh", "cyclonedds", "msgpack", "numpy"):
        with contextlib.suppress(PackageNotFoundError):
            out[pkg] = version(pkg)
    return out


def tls_cost_section(cases: list[dict[str, str]], rat: dict[str, dict[str, float]], ran: bool) -> list[str]:
    """What `--secure` costs: the same nodes over mutual TLS against plain TCP, this run."""
    if not ran:
        return []
    return [
        "## What `--secure` costs (omnizen over mutual TLS ÷ plain omnizen, this run)", "",
        "| payload | p50 latency | throughput |", "| --- | --- | --- |",
        *[f"| {c['label']} | {rat[c['key']].get('p50_tls_over_omnizen', float('nan')):.2f} | "
          f"{rat[c['key']].get('throughput_tls_over_omnizen', float('nan')):.2f} |" for c in cases],
        "",
    ]


def write_results(res: dict[str, Any], path_md: Path, path_json: Path) -> str:
    meta, cases = res["meta"], res["cases"]
    lat, thr, rat, sizes, codec = res["latency"], res["throughput"], res["ratios"], res["sizes"], res["codec"]
    systems = [s for s in SYSTEMS if s in meta["systems"]]
    names = {"omnizen": "omnizen Node", "omnizen_tls": "omnizen over mTLS", "zenoh": "raw Zenoh",
             "dds": "Cyclone DDS"}

    def lat_cell(key: str, s: str) -> str:
        m = lat[key][s]
        lost = f" ({m['lost']} lost)" if m["lost"] else ""
        return f"{m['p50_us']:.0f} / {m['p99_us']:.0f}{lost}"

    def thr_cell(key: str, s: str) -> str:
        m = thr.get(key, {}).get(s)
        if not m:
            return "-"
        loss = f", {m['loss']:.1%} lost" if m["loss"] > 0 else ""
        return f"{m['recv_rate'] / 1000:.1f}k{loss}"

    lines = [
        "# Transport: omnizen vs raw Zenoh vs Cyclone DDS (two processes)",
        "",
        f"Run {meta['date']} on {meta['cpus']} vCPUs shared with other work (1-min load average "
        f"{meta['load_start']} at start, {meta['load_end']} at end): compare systems within this run only; "
        "absolute numbers move a lot between runs.",
        f"CPU idle: {idle_text(meta['cpu_idle'])}.",
        f"{meta['samples']} paced pings per system and payload (one per {meta['period_s'] * 1e3:.0f} ms, "
        f"one in flight, after {meta['warmup']} warm-up), systems taking turns every {meta['chunk']} pings. "
        "One-way latency = round trip / 2. Throughput = messages received per second during a "
        f"{meta['flood_s']:.1f} s flood with lossless settings (median of {meta['flood_runs']} runs).",
        "",
        "## One-way latency, p50 / p99 (µs)",
        "",
        "| payload | bytes on the wire (omnizen / DDS) | " + " | ".join(names[s] for s in systems)
        + " | omnizen ÷ Zenoh p50 | omnizen ÷ DDS p50 |",
        "| --- | --- | " + " | ".join("---" for _ in systems) + " | --- | --- |",
    ]
    for c in cases:
        r = rat[c["key"]]
        size = f"{sizes[c['key']]['omnizen']} / {sizes[c['key']].get('dds', '-')}"
        lines.append(f"| {c['label']} | {size} | " + " | ".join(lat_cell(c["key"], s) for s in systems)
                     + f" | {r.get('p50_omnizen_over_zenoh', float('nan')):.2f}"
                     + f" | {r.get('p50_omnizen_over_dds', float('nan')):.2f} |")
    lines += [
        "",
        "## Throughput (messages/s received)",
        "",
        "| payload | " + " | ".join(names[s] for s in systems) + " | omnizen ÷ DDS |",
        "| --- | " + " | ".join("---" for _ in systems) + " | --- |",
    ]
    for c in cases:
        r = rat[c["key"]]
        lines.append(f"| {c['label']} | " + " | ".join(thr_cell(c["key"], s) for s in systems)
                     + f" | {r.get('throughput_omnizen_over_dds', float('nan')):.2f} |")
    lines += [
        "",
        "## Targets (ratios from this run)",
        "",
        "| payload | target | ratio | met |",
        "| --- | --- | --- | --- |",
        *[f"| {t['payload']} | {t['target']} | {t['ratio']:.2f} | {'yes' if t['met'] else '**no**'} |"
          for t in res["targets"]],
        "",
        *tls_cost_section(cases, rat, "omnizen_tls" in systems),
        "## omnizen codec cost per message (in-process, median µs)",
        "",
        "Back to back, and (CPU time) for a decode that follows 1 ms of sleep, as in a paced ping:",
        "on this VM, code that runs after an idle gap runs several times slower: the idle vCPU halts",
        "(see the CPU idle line above); with idle CPUs polling (`--cpu-latency-us 0`) most of that goes.",
        "",
        "| payload | encode | decode + validate | decode after 1 ms idle |",
        "| --- | --- | --- | --- |",
        *[f"| {c['label']} | {codec[c['key']]['encode_us']:.1f} | {codec[c['key']]['decode_us']:.1f} | "
          f"{codec[c['key']]['decode_after_idle_cpu_us']:.1f} |" for c in cases],
        "",
        "Notes:",
        "- omnizen = `Node` publishers/subscribers: validation + encode on publish, decode + validation",
        "  on the Zenoh thread, then the callback under the node's executor lock (on that thread when",
        "  the executor is idle); the echo node republishes the decoded message.",
        "- raw Zenoh sends the same msgpack bytes (+ an 8-byte ping id) and copies each payload out",
        "  with `to_bytes()`; same session config as omnizen (peers via a private router, no",
        "  multicast scouting; `**/flood` keys with blocking congestion control).",
        "- Cyclone DDS Python: IDL structs with fixed arrays (`array[float32, 360]` for the scan, the",
        "  grid's int8 cells as `array[uint8, 40000]` = Python `bytes`, since `bytes` members fail and",
        "  `int8` arrays are Python lists); reliable, KEEP_ALL; peers 127.0.0.1, no multicast.",
        "- Both systems carry 40 KB per grid here. omnizen's sessions compress network links (Zenoh's",
        "  LZ4, negotiated per link), which on one machine carry only payloads under 3 KB: larger ones",
        "  go through shared memory.",
        f"- Versions: {', '.join(f'{k} {v}' for k, v in meta['versions'].items())}.",
        "",
        "Written by `benchmarks/bench_transport.py`.",
        "",
    ]
    text = "\n".join(lines)
    path_md.write_text(text)
    path_json.write_text(json.dumps(res, indent=2) + "\n")
    return text


def run(args: argparse.Namespace) -> dict[str, Any]:
    started = time.monotonic()
    deadline = started + args.budget
    cases = [c for c in make_cases() if not args.cases or c.key in args.cases.split(",")]
    systems = [s for s in SYSTEMS if s in args.systems.split(",") and (s != "dds" or dds_idl is not None)]
    if dds_idl is None:
        print("cyclonedds is not installed (pip install -e '.[bench]'): DDS skipped", flush=True)
    load_start = round(os.getloadavg()[0], 2)
    codec = codec_costs(cases)
    with network(systems) as net:
        ns, echoes = net.ns, net.echoes
        clients: list[Client] = []
        try:
            if "omnizen" in systems:
                clients.append(OmnizenClient(cases, ns))
            if net.tls is not None:
                clients.append(OmnizenClient(cases, ns, net.tls, name="omnizen_tls"))
            if "zenoh" in systems:
                clients.append(ZenohClient(cases, ns))
            if "dds" in systems:
                clients.append(DdsClient(cases, net.domain))
            print(f"latency ({args.samples} samples per system and payload) ...", flush=True)
            lat = measure_latency(clients, cases, args, deadline)
            print("throughput ...", flush=True)
            thr = measure_throughput(clients, echoes, cases, args, deadline)
        finally:
            for client in clients:
                with contextlib.suppress(Exception):
                    client.close()
    rat = ratios(lat, thr)
    meta = {
        "date": time.strftime("%Y-%m-%d %H:%M"), "cpus": os.cpu_count(), "machine": platform.machine(),
        "load_start": load_start, "load_end": round(os.getloadavg()[0], 2), "systems": systems,
        "samples": args.samples, "warmup": args.warmup, "period_s": args.period, "chunk": args.chunk,
        "flood_s": args.flood, "flood_runs": args.flood_runs, "versions": versions(),
        "cpu_idle": cpu_idle_state(args.cpu_latency_us),
        "wall_s": round(time.monotonic() - started, 1),
    }
    return {"meta": meta, "cases": [{"key": c.key, "label": c.label} for c in cases],
            "sizes": payload_sizes(cases, "dds" in systems), "codec": codec, "latency": lat,
            "throughput": thr, "ratios": rat, "targets": targets(cases, rat)}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--samples", type=int, default=2000, help="pings per system and payload after warm-up")
    p.add_argument("--warmup", type=int, default=200)
    p.add_argument("--period", type=float, default=0.001, help="s between pings")
    p.add_argument("--chunk", type=int, default=50, help="pings per turn before the next system's turn")
    p.add_argument("--flood", type=float, default=1.0, help="s per throughput run")
    p.add_argument("--flood-runs", type=int, default=5)
    p.add_argument("--budget", type=float, default=240.0, help="s; later rounds are skipped past it")
    p.add_argument("--quick", action="store_true", help="a smoke run: 200 samples, short floods")
    p.add_argument("--systems", default=",".join(SYSTEMS), help="comma-separated subset")
    p.add_argument("--cases", default="", help="comma-separated payload keys (default: all)")
    p.add_argument("--out", default=str(RESULTS / "transport"), help="results path without suffix")
    p.add_argument("--cpu-latency-us", type=int, default=None, metavar="US",
                   help="hold this CPU wake-up latency limit during the run (root; 0 = idle CPUs poll)")
    p.add_argument("--echo", choices=SYSTEMS, help=argparse.SUPPRESS)
    p.add_argument("--ns", help=argparse.SUPPRESS)
    p.add_argument("--domain", type=int, default=0, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.echo:
        return echo_main(args.echo, args.ns, args.domain)
    if args.quick:
        args.samples, args.warmup, args.chunk, args.flood, args.flood_runs = 200, 50, 50, 0.3, 1
    with cpu_latency_request(args.cpu_latency_us):
        res = run(args)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    print(write_results(res, out.with_suffix(".md"), out.with_suffix(".json")))
    return 0


if __name__ == "__main__":
    sys.exit(main())
