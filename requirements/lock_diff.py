"""Name the packages of this interpreter's environment whose versions differ from a lock file.

`python requirements/lock_diff.py requirements/constraints.txt` prints one line per package
installed at another version than the lock names, or installed but not in the lock, and
exits 0 either way: it says what `make test-latest` tests beyond the lock, the tests judge.
Packages of the lock that are not installed (another extra's) are not listed.
"""

from __future__ import annotations

import re
import sys
from importlib import metadata

# Installer tooling and the project itself: never in the lock.
IGNORED = {"pip", "setuptools", "wheel", "omnizen"}


def canonical(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def read_lock(path: str) -> dict[str, str]:
    pins: dict[str, str] = {}
    with open(path) as f:
        for line in f:
            m = re.match(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s;#]+)", line)
            if m:
                pins[canonical(m[1])] = m[2]
    return pins


def installed() -> dict[str, str]:
    found: dict[str, str] = {}
    for dist in metadata.distributions():
        name = dist.metadata["Name"]
        if name:
            found[canonical(name)] = dist.version
    return found


def differences(lock: dict[str, str], have: dict[str, str]) -> list[str]:
    lines = []
    for name in sorted(have):
        if name in IGNORED:
            continue
        if name not in lock:
            lines.append(f"  {name} {have[name]} (not in the lock)")
        elif lock[name] != have[name]:
            lines.append(f"  {name} {lock[name]} -> {have[name]}")
    return lines


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print("usage: lock_diff.py LOCKFILE", file=sys.stderr)
        return 2
    lines = differences(read_lock(argv[0]), installed())
    if lines:
        print(f"{len(lines)} package(s) differ from {argv[0]} (lock -> installed):")
        print("\n".join(lines))
    else:
        print(f"every installed package is at the version {argv[0]} names")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
