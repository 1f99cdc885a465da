"""The network options every CLI command shares: namespace, router, and security.

`--secure DIR` (or OMNIZEN_SECURITY=DIR) runs the command's session over mutual TLS with the
access control of omnizen.stack.runtime.security, as `--identity` (default: the operator's for
the tools, the robot's for `launch`). `--insecure` accepts listening beyond loopback without it.
"""

from __future__ import annotations

import argparse
import os

from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.keys import OPERATOR
from omnizen.stack.runtime.security import SECURITY_ENV, Security
from omnizen.stack.runtime.transport import TransportConfig


def add_transport_args(p: argparse.ArgumentParser, *, identity: str = OPERATOR, ns_default: str | None = "") -> None:
    """Add --ns, --connect, --secure, --identity and --insecure to a command.

    `ns_default` "" means OMNIZEN_NS, else sbu; None leaves the namespace to the command (a group
    file names its own)."""
    default_ns = os.environ.get("OMNIZEN_NS", "sbu") if ns_default == "" else ns_default
    p.add_argument("--ns", default=default_ns,
                   help="namespace (default sbu)" if ns_default is not None else
                   "override the group's namespace (or OMNIZEN_NS)")
    p.add_argument("--connect", action="append", help="Zenoh endpoint (default tcp/127.0.0.1:7447)")
    p.add_argument("--secure", metavar="DIR", nargs="?", const="", default=None,
                   help=f"mutual TLS and access control with the keys in DIR (omnizen keys init); "
                        f"without DIR, {SECURITY_ENV}")
    p.add_argument("--identity", default=identity,
                   help=f"the certificate of the keys folder to show (default {identity})")
    p.add_argument("--insecure", action="store_true",
                   help="accept listening beyond loopback without --secure")


def transport_from_args(args: argparse.Namespace, namespace: str | None = None, *,
                        client: bool = True) -> TransportConfig:
    """The TransportConfig of a command's arguments, over the environment's.

    A tool (`client`) joins as a Zenoh client of the router: everything flows over its one
    link, so it works from another machine whose loopback the robot's nodes cannot reach (the
    nodes are peers of each other, listening on their own machine's loopback)."""
    tc = TransportConfig.from_env(identity=args.identity)
    if client:
        tc.mode = "client"
    security = None
    if args.secure is not None:
        folder = args.secure or os.environ.get(SECURITY_ENV, "")
        if not folder:
            raise ConfigError(f"--secure needs a keys folder (--secure DIR or {SECURITY_ENV}=DIR)")
        security = Security.load(folder, args.identity)
    return tc.with_overrides(connect=args.connect, security=security, insecure=args.insecure or None,
                             namespace=namespace or args.ns)
