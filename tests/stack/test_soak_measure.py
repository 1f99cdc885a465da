"""The soak benchmark's measurement helpers (omnizen.stack.evaluation.soak): seq gaps, growth."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time

import pytest

from omnizen.stack.evaluation.soak import (
    SeqGaps,
    group_processes,
    growth,
    process_name,
    process_usage,
    slope_per_hour,
)


def test_seq_gaps_count_missing_messages_per_topic_and_publisher() -> None:
    gaps = SeqGaps()
    for seq in (1, 2, 3, 6, 7, 10):  # 4, 5 and 8, 9 missing
        gaps.add("sensors/ir", "a", seq)
    for seq in (1, 2, 3):  # another publisher on the same topic: its own stream
        gaps.add("sensors/ir", "b", seq)
    assert gaps.add("clock", "a", 5) == 0  # joined late: the first seq seen is no loss
    assert gaps.add("clock", "a", 7) == 1
    ir = gaps.streams[("sensors/ir", "a")]
    assert (ir.lost, ir.gaps, ir.received, ir.first, ir.last) == (4, 2, 6, 1, 10)
    assert gaps.streams[("sensors/ir", "b")].lost == 0
    assert gaps.lost == 5 and gaps.received == 11
    assert gaps.lost_by_topic() == {"sensors/ir": 4, "clock": 1}


def test_seq_gaps_duplicates_and_reordering_are_not_loss() -> None:
    gaps = SeqGaps()
    for seq in (1, 2, 2, 3, 1, 4):
        gaps.add("t", "p", seq)
    s = gaps.streams[("t", "p")]
    assert (s.lost, s.duplicates, s.out_of_order, s.last) == (0, 1, 1, 4)


def test_growth_is_measured_from_the_baseline_sample_to_the_last() -> None:
    samples = [(0.0, 50.0), (30.0, 90.0), (60.0, 100.0), (70.0, 120.0), (1800.0, 105.0)]
    assert growth(samples, 60.0) == pytest.approx(5.0)
    assert growth(samples, 61.0) == pytest.approx(-12.5)  # the first sample after 61 s: 120
    assert math.isnan(growth(samples, 2000.0))  # no sample that late
    assert math.isnan(growth([(0.0, 0.0), (1.0, 5.0)], 0.0))  # a zero baseline


def test_slope_per_hour() -> None:
    samples = [(t, 100.0 + t / 36.0) for t in range(0, 600, 10)]  # +100 per hour
    assert slope_per_hour(samples, 60.0) == pytest.approx(100.0)
    assert math.isnan(slope_per_hour(samples[:1], 0.0))


def test_process_name_reads_a_node_or_the_router() -> None:
    assert process_name(["python", "-m", "omnizen.stack.runtime.noderun", "m:C", "--name", "sim"]) == "sim"
    assert process_name(["python", "-m", "omnizen.stack.runtime.router", "--listen", "tcp/x:1"]) == "router"
    assert process_name(["python", "-c", "pass"]) is None


def test_group_processes_finds_children_by_name() -> None:
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)", "--name", "napper"])
    try:
        for _ in range(100):  # the child's cmdline is there once it has exec'd
            found = group_processes(os.getpid())
            if "napper" in found:
                break
            time.sleep(0.02)
        assert found["napper"] == child.pid
        usage = process_usage(child.pid)
        assert usage is not None and usage.rss_kib > 0
        assert usage.threads >= 1 and usage.fds >= 3 and usage.cpu_s >= 0
    finally:
        child.kill()
        child.wait()
    assert process_usage(child.pid) is None
