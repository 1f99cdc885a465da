"""Live introspection of a running omnizen network: nodes, topics, echo, rate, publish.

Works from any terminal on the machine with no set-up: it joins through the same router
endpoint as the group (tcp/127.0.0.1:7447 unless OMNIZEN_CONNECT says otherwise).
"""

from __future__ import annotations

import json
import math
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import IO, Any

import numpy as np
import zenoh
import zenoh.ext as zext

from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.errors import DecodeError
from omnizen.stack.runtime.node import LATCHED_TOPICS, topic_key
from omnizen.stack.runtime.transport import TransportConfig
from omnizen.stack.runtime.transport import open_session as open_zenoh_session


@contextmanager
def open_session(transport: TransportConfig | None = None) -> Iterator[zenoh.Session]:
    session = open_zenoh_session((transport or TransportConfig.from_env()).zenoh_config())
    wait_connected(session)
    try:
        yield session
    finally:
        session.close()


def wait_connected(session: zenoh.Session, timeout: float = 1.0, settle: float = 0.2) -> bool:
    """Wait until the session reaches a router or peer, then let routes settle.

    Queries made before that see an empty network."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if list(session.info.routers_zid()) or list(session.info.peers_zid()):
            time.sleep(settle)
            return True
        time.sleep(0.02)
    return False


def _liveliness_keys(session: zenoh.Session, selector: str, timeout: float) -> list[str]:
    """Live tokens matching `selector`. An empty answer is asked again until `timeout`: a
    session that has just joined may hear back before the routes to every peer are up."""
    deadline = time.monotonic() + timeout
    while True:
        replies = session.liveliness().get(selector, timeout=max(0.2, timeout / 2))
        keys = sorted(str(r.ok.key_expr) for r in replies if r.ok is not None)
        if keys or time.monotonic() >= deadline:
            return keys
        time.sleep(0.2)


def token_alive(session: zenoh.Session, key: str, timeout: float = 1.0) -> bool:
    """Whether someone holds the liveliness token `key` (asked until `timeout`)."""
    return bool(_liveliness_keys(session, key, timeout))


def list_nodes(session: zenoh.Session, ns: str, timeout: float = 1.0) -> list[str]:
    """Names of the nodes holding a liveliness token under `ns`."""
    prefix = f"{ns}/@node/"
    return [k[len(prefix):] for k in _liveliness_keys(session, prefix + "*", timeout)]


@dataclass
class TopicInfo:
    topic: str
    types: set[str] = field(default_factory=set)
    publishers: set[str] = field(default_factory=set)
    subscribers: set[str] = field(default_factory=set)


def list_topics(session: zenoh.Session, ns: str, timeout: float = 1.0) -> dict[str, TopicInfo]:
    """Topics announced by live publishers/subscribers, with their types and nodes."""
    topics: dict[str, TopicInfo] = {}
    for role in ("pub", "sub"):
        prefix = f"{ns}/@{role}/"
        for key in _liveliness_keys(session, prefix + "**", timeout):
            node, type_name, topic = key[len(prefix):].split("/", 2)
            info = topics.setdefault(topic, TopicInfo(topic))
            info.types.add(type_name)
            (info.publishers if role == "pub" else info.subscribers).add(node)
    return dict(sorted(topics.items()))


def format_topics(topics: dict[str, TopicInfo]) -> str:
    if not topics:
        return "(no topics: is a group running, on this namespace and router?)"
    width = max(len(t) for t in topics)
    lines = []
    for t, info in topics.items():
        pubs = ",".join(sorted(info.publishers)) or "-"
        subs = ",".join(sorted(info.subscribers)) or "-"
        lines.append(f"{t:<{width}}  {'|'.join(sorted(info.types)):<16} pub: {pubs:<24} sub: {subs}")
    return "\n".join(lines)


def _plain(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_plain(v) for v in value]
    return value


def format_message(topic: str, msg: msgs.Message, as_json: bool) -> str:
    """One message for a human (YAML-like, arrays abbreviated) or a machine (one JSON line)."""
    data = _plain(msg.to_dict())
    if as_json:
        return json.dumps({"topic": topic, **data}, separators=(",", ":"))
    lines = [f"--- {topic} [{msg.TYPE}]"]
    for key, value in data.items():
        if key == "type":
            continue
        if isinstance(value, list) and len(json.dumps(value)) > 120:
            flat = np.asarray(msg.to_dict()[key], dtype=float).ravel()
            value = f"[{len(flat)} values: min {flat.min():.4g} max {flat.max():.4g}]" if flat.size else "[]"
        elif isinstance(value, list):
            value = json.dumps(value)
        lines.append(f"{key}: {value}")
    return "\n".join(lines)


def echo(
    session: zenoh.Session, ns: str, topic: str, *, once: bool = False, count: int = 0,
    as_json: bool = False, timeout: float | None = None, out: IO[str] = sys.stdout,
) -> int:
    """Print decoded messages on `{ns}/{topic}` (wildcards allowed). Returns how many printed."""
    done = threading.Event()
    printed = 0
    limit = 1 if once else count
    lock = threading.Lock()
    prefix_len = len(ns) + 1

    def on_sample(sample: zenoh.Sample) -> None:
        nonlocal printed
        key = str(sample.key_expr)[prefix_len:]
        try:
            msg = msgs.decode(sample.payload.to_bytes())
            text = format_message(key, msg, as_json)
        except DecodeError as exc:
            text = json.dumps({"topic": key, "error": str(exc)}) if as_json else f"--- {key}: undecodable: {exc}"
        with lock:
            if done.is_set():
                return
            print(text, file=out, flush=True)
            printed += 1
            if limit and printed >= limit:
                done.set()

    key = topic_key(ns, topic)
    sub: Any
    if topic in LATCHED_TOPICS:
        sub = zext.declare_advanced_subscriber(session, key, on_sample,
                                               history=zext.HistoryConfig(detect_late_publishers=True))
    else:
        sub = session.declare_subscriber(key, on_sample)
    try:
        done.wait(timeout)
    except KeyboardInterrupt:
        pass
    finally:
        sub.undeclare()
    return printed


@dataclass
class RateStats:
    count: int
    rate: float
    mean_period: float
    min_period: float
    max_period: float
    std_period: float

    def line(self) -> str:
        return (f"rate {self.rate:9.2f} Hz  n={self.count}  period min {self.min_period * 1e3:.2f} ms  "
                f"max {self.max_period * 1e3:.2f} ms  std {self.std_period * 1e3:.2f} ms")


def rate_stats(arrivals: list[float]) -> RateStats | None:
    """Arrival-time statistics (wall seconds)."""
    if len(arrivals) < 2:
        return None
    periods = np.diff(np.asarray(arrivals))
    mean = float(periods.mean())
    return RateStats(len(arrivals), 1.0 / mean if mean > 0 else math.inf, mean, float(periods.min()),
                     float(periods.max()), float(periods.std()))


def hz(
    session: zenoh.Session, ns: str, topic: str, *, window: int = 1000, duration: float | None = None,
    report_every: float = 1.0, out: IO[str] = sys.stdout,
) -> RateStats | None:
    """Measure the arrival rate of a topic, printing a line every `report_every` seconds."""
    arrivals: list[float] = []
    lock = threading.Lock()

    def on_sample(_sample: zenoh.Sample) -> None:
        with lock:
            arrivals.append(time.monotonic())
            del arrivals[:-window]

    sub = session.declare_subscriber(topic_key(ns, topic), on_sample)
    end = math.inf if duration is None else time.monotonic() + duration
    stats = None
    try:
        while time.monotonic() < end:
            time.sleep(min(report_every, max(0.0, end - time.monotonic())))
            with lock:
                stats = rate_stats(list(arrivals))
            print(stats.line() if stats else "no messages yet", file=out, flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        sub.undeclare()
    return stats


def build_message(topic: str, text: str) -> msgs.Message:
    """Parse the JSON for `omnizen topic pub` and validate it against the topic's schema."""
    try:
        kind = msgs.topic_type(topic)
    except KeyError as exc:
        raise DecodeError(str(exc.args[0])) from None
    try:
        data = json.loads(text) if text.strip() else {}
    except json.JSONDecodeError as exc:
        raise DecodeError(f"invalid JSON: {exc}") from None
    return kind.from_dict(data)


def publish(
    session: zenoh.Session, ns: str, topic: str, msg: msgs.Message, *, rate: float = 0.0,
    count: int = 1, out: IO[str] = sys.stdout,
) -> int:
    """Publish `msg` once, `count` times, or forever at `rate` Hz (count 0). Returns sent."""
    key = topic_key(ns, topic)
    pub: Any = (zext.declare_advanced_publisher(session, key, cache=zext.CacheConfig(max_samples=1),
                                                publisher_detection=True)
                if topic in LATCHED_TOPICS else session.declare_publisher(key))
    time.sleep(0.3)  # let subscribers' interest reach us before the first sample
    sent = 0
    period = 1.0 / rate if rate > 0 else 0.0
    next_t = time.monotonic()
    try:
        while count == 0 or sent < count:
            msg.header.seq = sent + 1
            msg.header.stamp = time.time()
            pub.put(msg.encode())
            sent += 1
            if count and sent >= count:
                break
            next_t += period or 0.1
            time.sleep(max(0.0, next_t - time.monotonic()))
    except KeyboardInterrupt:
        pass
    if topic in LATCHED_TOPICS:
        time.sleep(0.5)  # stay long enough for late joiners to fetch the cached value
    pub.undeclare()
    print(f"published {sent} {msg.TYPE} on {key}", file=out)
    return sent
