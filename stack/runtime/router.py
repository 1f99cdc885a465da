"""A Zenoh router for one machine: `omnizen router [--listen tcp/127.0.0.1:7447]`.

Peers connect to it to find each other (gossip); their data then flows peer to peer. It
plays the part of ROS 2's `rmw_zenohd`, so either one serves a group.

It ends on SIGINT/SIGTERM like a node does: a clean close first, and the kernel (SIGALRM's
default action) once SHUTDOWN_DEADLINE_S have passed, so a close or an exit that hangs in a
C call still ends. Started by a supervisor (SUPERVISOR_PID_ENV), it also ends once that
supervisor is no longer its parent, in case the death signal was lost.
"""

from __future__ import annotations

import argparse
import os
import sys
import threading

from omnizen.stack.runtime.lifecycle import SUPERVISOR_PID_ENV, DeadlineShutdown, watch_parent
from omnizen.stack.runtime.transport import DEFAULT_ROUTER, TransportConfig, open_session


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="omnizen router", description=__doc__)
    p.add_argument("--listen", action="append", help=f"endpoint(s) to listen on (default {DEFAULT_ROUTER})")
    p.add_argument("--zenoh-config", help="a Zenoh JSON5 config file")
    args = p.parse_args(argv)
    tc = TransportConfig(connect=[], listen=args.listen or [DEFAULT_ROUTER],
                         config_file=args.zenoh_config, mode="router")
    stop = threading.Event()
    shutdown = DeadlineShutdown(stop.set, lambda line: print(f"router: {line}", file=sys.stderr, flush=True))
    shutdown.install()
    supervisor = os.environ.get(SUPERVISOR_PID_ENV, "")
    if supervisor.isdigit():
        if int(supervisor) != os.getppid():
            # The supervisor died before this process got this far; its death signal may
            # have landed between fork and exec, where nothing of this program handles it.
            print("router: supervisor gone before the router started", file=sys.stderr)
            return 1
        watch_parent(int(supervisor), shutdown.supervisor_gone)
    try:
        session = open_session(tc.zenoh_config())
    except Exception as exc:
        print(f"error: cannot start router on {tc.listen}: {exc}", file=sys.stderr)
        return 1
    print(f"router {session.info.zid()} listening on {', '.join(tc.listen)}", file=sys.stderr, flush=True)
    stop.wait()
    session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
