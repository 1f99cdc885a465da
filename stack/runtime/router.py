"""A Zenoh router for one machine: `omnizen router [--listen tcp/127.0.0.1:7447]`.

Peers connect to it to find each other (gossip); their data then flows peer to peer. It
plays the part of ROS 2's `rmw_zenohd`, so either one serves a group.

It ends on SIGINT/SIGTERM like a node does: a clean close first, and the kernel (SIGALRM's
default action) once SHUTDOWN_DEADLINE_S have passed, so a close or an exit that hangs in a
C call still ends. Started by a supervisor (SUPERVISOR_PID_ENV), it also ends once that
supervisor is no longer its parent, in case the death signal was lost.

`--secure DIR` (or OMNIZEN_SECURITY) runs it over mutual TLS with the access control of
omnizen.stack.runtime.security; listening beyond loopback without it is refused unless
`--insecure`.
"""

from __future__ import annotations

import argparse
import os
import sys

from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.keys import ROBOT
from omnizen.stack.runtime.lifecycle import (
    SUPERVISOR_PID_ENV,
    DeadlineShutdown,
    StopFlag,
    watch_parent,
)
from omnizen.stack.runtime.security import Security
from omnizen.stack.runtime.transport import DEFAULT_ROUTER, TransportConfig, open_session


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="omnizen router", description=__doc__)
    p.add_argument("--listen", action="append", help=f"endpoint(s) to listen on (default {DEFAULT_ROUTER})")
    p.add_argument("--zenoh-config", help="a Zenoh JSON5 config file")
    p.add_argument("--secure", metavar="DIR", help="keys folder (omnizen keys init): mutual TLS and access control")
    p.add_argument("--ns", default=os.environ.get("OMNIZEN_NS", "sbu"),
                   help="the namespace whose operator rules the access control holds (default sbu)")
    p.add_argument("--insecure", action="store_true",
                   help="accept listening beyond loopback without --secure")
    args = p.parse_args(argv)
    try:
        tc = TransportConfig.from_env(identity=ROBOT)
        if args.secure:
            tc.security = Security.load(args.secure, ROBOT)
        if tc.security:
            tc.security = tc.security.for_namespace(args.ns)
        tc.connect, tc.listen, tc.mode = [], args.listen or [DEFAULT_ROUTER], "router"
        tc.config_file = args.zenoh_config or tc.config_file
        tc.insecure = tc.insecure or args.insecure
        config = tc.zenoh_config()
    except ConfigError as exc:
        print(f"error: router: {exc}", file=sys.stderr)
        return 2
    stop = StopFlag()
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
        session = open_session(config)
    except Exception as exc:
        print(f"error: cannot start router on {tc.listen_endpoints}: {exc}", file=sys.stderr)
        return 1
    secured = f" (mutual TLS, access control for {tc.security.namespace}/)" if tc.security else ""
    print(f"router {session.info.zid()} listening on {', '.join(tc.listen_endpoints)}{secured}",
          file=sys.stderr, flush=True)
    stop.wait()
    session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
