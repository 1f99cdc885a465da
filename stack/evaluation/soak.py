"""What a soak run measures, as pure helpers: message loss from header seq gaps, memory growth
from RSS samples, and the processes of a supervised group (benchmarks/bench_soak.py).

- `SeqGaps` counts, per (topic, publisher), the messages missing between the seqs it saw. A
  publisher stamps `header.seq` 1, 2, 3, ... per topic (`TypedPublisher`); a restarted node
  is a new publisher (a new Zenoh session), so its seqs start a stream of their own.
- `growth` is the change of a series of (time, value) samples from the sample at (or first
  after) a baseline time to the last one, in percent of the baseline.
- `group_processes` finds a supervisor's node processes (children of this process) by the
  `--name` on their command line; `process_usage` reads one's resident set, threads, open
  descriptors and CPU time from /proc.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

ROUTER = "router"  # the group's Zenoh router, when the supervisor started one


@dataclass
class SeqStream:
    """One publisher's seqs on one topic, as one subscriber saw them."""

    first: int  # the first seq seen (a subscriber that joins late starts above 1)
    last: int
    received: int = 1
    lost: int = 0  # seqs skipped between the first and the last
    gaps: int = 0  # how many skips
    duplicates: int = 0  # a seq equal to the last one again
    out_of_order: int = 0  # a seq below the last one (not expected on a reliable link)

    def add(self, seq: int) -> int:
        """Take one seq; return how many messages it shows lost."""
        self.received += 1
        if seq == self.last + 1:
            self.last = seq
            return 0
        if seq == self.last:
            self.duplicates += 1
            return 0
        if seq < self.last:
            self.out_of_order += 1
            return 0
        missing = seq - self.last - 1
        self.lost += missing
        self.gaps += 1
        self.last = seq
        return missing


@dataclass
class SeqGaps:
    """Header-seq gap counting per (topic, publisher); see the module docstring."""

    streams: dict[tuple[str, str], SeqStream] = field(default_factory=dict)

    def add(self, topic: str, publisher: str, seq: int) -> int:
        """Take one message's seq; return how many messages it shows lost on its stream."""
        stream = self.streams.get((topic, publisher))
        if stream is None:
            self.streams[(topic, publisher)] = SeqStream(first=seq, last=seq)
            return 0
        return stream.add(seq)

    @property
    def lost(self) -> int:
        return sum(s.lost for s in self.streams.values())

    @property
    def received(self) -> int:
        return sum(s.received for s in self.streams.values())

    def lost_by_topic(self) -> dict[str, int]:
        """Messages lost per topic, over all its publishers (every topic seen, 0 included)."""
        out: dict[str, int] = {}
        for (topic, _), s in self.streams.items():
            out[topic] = out.get(topic, 0) + s.lost
        return out


def growth(samples: Sequence[tuple[float, float]], baseline_t: float) -> float:
    """Percent change from the first sample at or after `baseline_t` to the last sample
    (NaN when no sample is that late or the baseline value is 0). Samples in time order."""
    base = next((v for t, v in samples if t >= baseline_t), None)
    if base is None or base == 0:
        return math.nan
    return 100.0 * (samples[-1][1] - base) / base


def slope_per_hour(samples: Sequence[tuple[float, float]], since_t: float) -> float:
    """Least-squares slope of the samples at or after `since_t`, per hour of their time (s);
    NaN with fewer than two such samples."""
    pts = [(t, v) for t, v in samples if t >= since_t]
    if len(pts) < 2:
        return math.nan
    mt = sum(t for t, _ in pts) / len(pts)
    mv = sum(v for _, v in pts) / len(pts)
    var = sum((t - mt) ** 2 for t, _ in pts)
    if var == 0:
        return math.nan
    return 3600.0 * sum((t - mt) * (v - mv) for t, v in pts) / var


def _cmdline(pid: int) -> list[str]:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").split("\0")
    except OSError:
        return []


def _parent(pid: int) -> int:
    try:
        # /proc/PID/stat: "pid (comm) state ppid ..."; comm may hold spaces and parentheses
        return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
    except (OSError, IndexError, ValueError):
        return -1


def process_name(cmdline: Iterable[str]) -> str | None:
    """The group member a command line runs: a node's `--name`, the router, or None."""
    args = list(cmdline)
    if "--name" in args[:-1]:
        return args[args.index("--name") + 1]
    if "omnizen.stack.runtime.router" in args:
        return ROUTER
    return None


def group_processes(parent: int) -> dict[str, int]:
    """name -> pid of the node processes (and the router) that are children of `parent`."""
    found: dict[str, int] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit() and _parent(int(entry.name)) == parent:
            name = process_name(_cmdline(int(entry.name)))
            if name is not None:
                found[name] = int(entry.name)
    return found


@dataclass(frozen=True)
class Usage:
    """What a process holds at one moment (from /proc)."""

    rss_kib: int  # VmRSS
    threads: int
    fds: int  # open file descriptors
    cpu_s: float  # user + system CPU time so far


def process_usage(pid: int) -> Usage | None:
    """RSS, threads, open descriptors and CPU time of a process; None if it is gone."""
    try:
        fields = dict(line.split(":", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines()
                      if ":" in line)
        stat = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        fds = sum(1 for _ in Path(f"/proc/{pid}/fd").iterdir())
        ticks = os.sysconf("SC_CLK_TCK")
        # stat after the comm: state ppid ... utime (field 14) and stime (15) are at 11 and 12
        return Usage(rss_kib=int(fields["VmRSS"].split()[0]), threads=int(fields["Threads"]), fds=fds,
                     cpu_s=(int(stat[11]) + int(stat[12])) / ticks)
    except (OSError, ValueError, IndexError, KeyError):
        return None
