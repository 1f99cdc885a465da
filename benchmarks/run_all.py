"""Run every benchmark (`make bench`): each `benchmarks/bench_*.py` in its own process, in turn.

Results land in benchmarks/results/ (one markdown table per benchmark, written by the
benchmark itself); this runner prints a progress line per benchmark and an index file.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
TIMEOUT_S = 1800
# Longer limits for the long ones: bench_slam's full run is 60 explorations (hours); bench_soak
# laps the room for 30 minutes; bench_chaos makes three maze runs through processes of up to 30 min each.
TIMEOUTS_S = {"bench_slam": 12 * 3600, "bench_soak": 2700, "bench_chaos": 3 * 1800 + 60}


def main(argv: list[str]) -> int:
    only = set(argv)
    benches = sorted(p for p in HERE.glob("bench_*.py") if not only or p.stem.removeprefix("bench_") in only)
    RESULTS.mkdir(exist_ok=True)
    rows, failed = [], 0
    for i, bench in enumerate(benches, 1):
        print(f"[{i}/{len(benches)}] {bench.name} ...", flush=True)
        t0 = time.monotonic()
        try:
            code = subprocess.run([sys.executable, str(bench)], cwd=HERE.parent,
                                  timeout=TIMEOUTS_S.get(bench.stem, TIMEOUT_S)).returncode
        except subprocess.TimeoutExpired:
            code = -1
        elapsed = time.monotonic() - t0
        failed += code != 0
        rows.append(f"| {bench.stem} | {'ok' if code == 0 else f'FAILED ({code})'} | {elapsed:.0f} s |")
        print(f"[{i}/{len(benches)}] {bench.name}: {'ok' if code == 0 else 'FAILED'} in {elapsed:.0f} s", flush=True)
    index = ["# Benchmark runs", "", f"Last `make bench`: {time.strftime('%Y-%m-%d %H:%M')}", "",
             "| benchmark | status | wall time |", "| --- | --- | --- |", *rows, ""]
    (RESULTS / "INDEX.md").write_text("\n".join(index))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
