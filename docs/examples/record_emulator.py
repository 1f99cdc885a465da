"""Make the example bag docs/examples/emulator_wallfollow.mcap: the hardware stack on the
firmware emulator, as on the robot (wall time, the serial driver, no simulator), wall
following in the emulator's box for DURATION seconds, every topic recorded.

    .venv/bin/python docs/examples/record_emulator.py [--duration 20] [--out FILE.mcap]

It runs `omnizen launch configs/hardware/emulated_wallfollow.toml --record OUT` on a private
loopback port and namespace, stops it with SIGINT, and prints `omnizen bag info`.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from omnizen.stack.runtime.transport import free_tcp_port

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--duration", type=float, default=20.0, help="wall seconds of driving recorded")
    p.add_argument("--out", type=Path, default=HERE / "emulator_wallfollow.mcap")
    args = p.parse_args()
    args.out.unlink(missing_ok=True)
    port = free_tcp_port()
    env = {**os.environ, "OMNIZEN_CONNECT": f"tcp/127.0.0.1:{port}", "OMNIZEN_LISTEN": "tcp/127.0.0.1:0"}
    cmd = [sys.executable, "-m", "omnizen.stack.cli.main", "launch", "configs/hardware/emulated_wallfollow.toml",
           "--ns", "emu", "--record", str(args.out)]
    proc = subprocess.Popen(cmd, cwd=REPO, env=env)
    try:
        time.sleep(args.duration)
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)
    return subprocess.call([sys.executable, "-m", "omnizen.stack.cli.main", "bag", "info", str(args.out)], cwd=REPO)


if __name__ == "__main__":
    sys.exit(main())
