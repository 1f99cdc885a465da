"""`omnizen keys init DIR`: the CA and the robot's and an operator's certificates; `omnizen keys add DIR
NAME`: one more identity signed by that CA (docs/security.md)."""

from __future__ import annotations

import argparse
import sys

from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.keys import DEFAULT_HOSTS, add_identity, init_keys


def main_keys(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="omnizen keys", description=__doc__)
    verbs = p.add_subparsers(dest="verb", metavar="<verb>", required=True)
    i = verbs.add_parser("init", help="make a CA, the robot's and an operator's certificates in DIR")
    i.add_argument("dir")
    i.add_argument("--hosts", nargs="*", default=[],
                   help=f"more names the robot is reached as (always: {', '.join(DEFAULT_HOSTS)})")
    i.add_argument("--days", type=int, default=365, help="validity (default 365)")
    i.add_argument("--force", action="store_true", help="replace existing files")
    a = verbs.add_parser("add", help="sign one more identity NAME (CN omnizen-NAME) with DIR's CA")
    a.add_argument("dir")
    a.add_argument("name")
    a.add_argument("--hosts", nargs="*", default=[], help="more names it is reached as")
    a.add_argument("--days", type=int, default=365, help="validity (default 365, at most the CA's)")
    a.add_argument("--force", action="store_true", help="replace existing files")
    args = p.parse_args(argv)
    try:
        if args.verb == "init":
            store = init_keys(args.dir, hosts=tuple(args.hosts), days=args.days, force=args.force)
            print(f"keys in {store.folder}: ca.pem (ca.key: keep it off the robot), robot.pem/.key, "
                  "operator.pem/.key", file=sys.stderr)
        else:
            ident = add_identity(args.dir, args.name, hosts=tuple(args.hosts), days=args.days, force=args.force)
            print(f"{ident.certificate} and {ident.private_key}: CN {ident.common_name}", file=sys.stderr)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0
