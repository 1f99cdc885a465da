"""What recording costs: the maze Bug2 run through processes, with and without `--record`.

Issue 17's target: recording every topic of the run (truth included) adds at most 5 % to its
wall time. Each pair runs `omnizen scenario maze --behaviour bug2` (configs/bug2.toml through
processes, lockstep: the same run each time) once plain and once with `--record`, in
alternating order (ABBA), so drift in the machine's load falls on both. Sensors: the robot's
own (encoders + sonar + IR), as the group file sets them.

The recorder is its own process, at a lower CPU priority (`nice` 10: RECORDER_NICE), so on a
busy machine it takes the CPU the group leaves idle. Also checks that nothing was lost: the
bag's counts per topic equal the recorder's own tally (kept in the bag).

Run: .venv/bin/python benchmarks/bench_recording.py [--pairs 4] [--world maze]
Writes benchmarks/results/recording.md and recording.json.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from omnizen.stack.evaluation.scenario import ScenarioOptions, ScenarioRunner
from omnizen.stack.recording.bag import BagReader
from omnizen.stack.recording.recorder_node import RECORDER_NICE
from omnizen.stack.runtime.testing import private_network

RESULTS = Path(__file__).resolve().parent / "results"
TARGET = 1.05  # recorded / plain wall time, medians


def run(world: str, record: Path | None, in_process: bool) -> dict[str, Any]:
    transport, ns = (None, None) if in_process else private_network()
    opts = ScenarioOptions(world=world, behaviour="bug2", record=str(record) if record else None,
                           in_process=in_process)
    with open(os.devnull, "w") as quiet:
        r = ScenarioRunner(opts, transport=transport, namespace=ns, log=quiet).run()
    out: dict[str, Any] = {"outcome": r.outcome, "sim_time_s": r.sim_time_s, "wall_time_s": r.wall_time_s,
                           "path_length_m": r.path_length_m}
    if record is not None:
        assert r.recording is not None
        summary = BagReader(record).summary()
        counts = {t: s.count for t, s in summary.topics.items()}
        out.update(messages=r.recording["messages"], bag_mb=round(summary.bytes / 1e6, 2),
                   lossless=counts == r.recording["topics"], topics=len(counts))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--pairs", type=int, default=4, help="pairs through processes")
    p.add_argument("--in-process-pairs", type=int, default=2, help="pairs in-process (one process, lockstep)")
    p.add_argument("--world", default="maze")
    args = p.parse_args(argv)
    started = time.strftime("%Y-%m-%d %H:%M")
    load0 = os.getloadavg()[0]
    modes = {"processes": measure(args.world, args.pairs, False), "in-process": measure(args.world,
                                                                                       args.in_process_pairs, True)}
    ok = all(m["met"] for m in modes.values() if m["pairs"])
    data = {"started": started, "world": args.world, "load_at_start": load0, "target": TARGET, "modes": modes,
            "met": ok}
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "recording.json").write_text(json.dumps(data, indent=1))
    lines = [
        "# Recording overhead (issue 17)", "",
        f"Run {started} by `benchmarks/bench_recording.py --pairs {args.pairs} --in-process-pairs "
        f"{args.in_process_pairs} --world {args.world}`: `omnizen scenario {args.world} --behaviour bug2` in lockstep "
        "(the same run each time), sensors encoders + sonar + IR, plain and with `--record` (every topic, truth "
        f"included), in ABBA order. Load average at the start {load0:.1f} (2 cores). Through processes the "
        f"recorder is its own process at nice {RECORDER_NICE}; in-process it is a node on the in-memory bus.", "",
        "| mode | pair | plain wall s | recorded wall s | ratio | sim s | messages | bag MB | bag = recorder's tally |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for mode, m in modes.items():
        for i, (a, b) in enumerate(zip(m["plain"], m["recorded"], strict=True), 1):
            lines.append(f"| {mode} | {i} | {a['wall_time_s']:.1f} | {b['wall_time_s']:.1f} | "
                         f"{b['wall_time_s'] / a['wall_time_s']:.3f} | {b['sim_time_s']:.1f} | {b['messages']} | "
                         f"{b['bag_mb']} | {'yes' if b['lossless'] else 'NO'} |")
    lines.append("")
    for mode, m in modes.items():
        if m["pairs"]:
            lines.append(f"- **{mode}: median wall time plain {m['median_plain_s']:.1f} s, recorded "
                         f"{m['median_recorded_s']:.1f} s: ratio {m['ratio']:.3f}** (target ≤ {TARGET}: "
                         f"{'met' if m['ratio'] <= TARGET else 'MISSED'}); every bag = its recorder's tally: "
                         f"{'yes' if m['lossless'] else 'NO'}; the same run each time: {'yes' if m['same_run'] else 'NO'}.")
    lines.append("")
    (RESULTS / "recording.md").write_text("\n".join(lines))
    print("\n".join(lines[-3:]))
    return 0 if ok else 1


def measure(world: str, pairs: int, in_process: bool) -> dict[str, Any]:
    """`pairs` plain/recorded pairs in ABBA order: the runs, medians and their ratio."""
    plain: list[dict[str, Any]] = []
    recorded: list[dict[str, Any]] = []
    mode = "in-process" if in_process else "processes"
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(pairs):
            order = ("plain", "record") if i % 2 == 0 else ("record", "plain")
            for kind in order:
                bag = Path(tmp) / f"run{i}.mcap" if kind == "record" else None
                result = run(world, bag, in_process)
                (recorded if bag else plain).append(result)
                print(f"{mode} pair {i + 1}/{pairs} {kind:<6} {result['outcome']:<9} {result['sim_time_s']:7.1f} s sim "
                      f"{result['wall_time_s']:7.1f} s wall" + (f"  {result['messages']} msgs, {result['bag_mb']} MB"
                                                                if bag else ""), flush=True)
    if not pairs:
        return {"pairs": 0, "plain": [], "recorded": [], "met": True}
    median_plain = statistics.median(r["wall_time_s"] for r in plain)
    median_rec = statistics.median(r["wall_time_s"] for r in recorded)
    ratio = median_rec / median_plain
    same_run = all(abs(a["path_length_m"] - b["path_length_m"]) < 1e-3 for a, b in zip(plain, recorded, strict=True))
    lossless = all(r["lossless"] for r in recorded)
    return {"pairs": pairs, "plain": plain, "recorded": recorded, "median_plain_s": median_plain,
            "median_recorded_s": median_rec, "ratio": ratio, "lossless": lossless, "same_run": same_run,
            "met": ratio <= TARGET and lossless and same_run}


if __name__ == "__main__":
    sys.exit(main())
