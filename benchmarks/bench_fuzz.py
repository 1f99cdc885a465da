"""Fuzz every shipped node's inputs, and the serial driver's link, at the full count.

Run: .venv/bin/python benchmarks/bench_fuzz.py [COUNT]  → benchmarks/results/fuzz.md and .json

10⁴ hostile payloads per subscribed topic of every node the shipped groups launch
(omnizen.stack.evaluation.fuzz), and 10⁴ hostile chunks into the driver core. The test suite
runs the same fuzz at a smaller count (tests/stack/test_fuzz.py): the full one takes tens of
minutes on a 2-vCPU machine.
"""

from __future__ import annotations

import json
import platform
import sys
import time
from pathlib import Path

from omnizen.stack.evaluation.fuzz import fuzz_driver_link, fuzz_nodes, shipped_nodes, summary_line

RESULTS = Path(__file__).parent / "results"
SEED = 0


def main(count: int = 10_000) -> int:
    t0 = time.monotonic()
    results = fuzz_nodes(shipped_nodes(), count, SEED, progress=lambda r: print(summary_line(r), flush=True))
    link = fuzz_driver_link(count, SEED)
    wall = time.monotonic() - t0
    lines = [
        "# Fuzz", "",
        f"{count} hostile payloads per subscribed topic (seed {SEED}), every node configuration the shipped "
        f"groups launch; {platform.processor() or platform.machine()}, Python {platform.python_version()}. "
        f"Total wall time {wall:.0f} s.", "",
        "| node | groups | topics | payloads | decode rejections | semantic rejections | crashes "
        "| callback errors | max abs cmd/wheels (rad/s) | works after | wall s |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in results:
        if r.skipped:
            lines.append(f"| {r.node} | {', '.join(r.groups)} | skipped: {r.skipped} | | | | | | | | |")
            continue
        dec = sum(t.decode_rejections for t in r.topics)
        sem = sum(t.semantic_rejections for t in r.topics)
        groups = ", ".join(r.groups[:3]) + (f" (+{len(r.groups) - 3})" if len(r.groups) > 3 else "")
        lines.append(f"| {r.node} | {groups} | {len(r.topics)} | {r.payloads} | {dec} | {sem} | {len(r.crashes)} "
                     f"| {r.callback_errors} | {r.max_abs_wheels:.2f} | {r.still_works} | {r.wall_s:.1f} |")
    lines += [
        "", "## Serial driver link", "",
        "| chunks | bytes | decoder rejections | value rejections | readings checked | crashes | violations "
        "| max abs setpoint (rad/s) | works after | wall s |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
        f"| {link.frames} | {link.bytes_in} | {link.decoder_rejections} | {link.value_rejections} | {link.readings} "
        f"| {len(link.crashes)} | {len(link.violations)} | {link.max_abs_setpoint:.2f} | {link.still_works} "
        f"| {link.wall_s:.1f} |", "",
    ]
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "fuzz.md").write_text("\n".join(lines))
    doc = {"count": count, "seed": SEED, "wall_s": wall, "nodes": [r.to_json() for r in results],
           "link": {**vars(link), "ok": link.ok}}
    (RESULTS / "fuzz.json").write_text(json.dumps(doc, indent=2, default=str))
    ok = all(r.ok for r in results) and link.ok
    print(f"fuzz: {'ok' if ok else 'FAILED'} in {wall:.0f} s", flush=True)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main(int(sys.argv[1]) if len(sys.argv) > 1 else 10_000))
