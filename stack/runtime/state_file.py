"""A node's state on disk, so that a node the supervisor restarts carries on where it was.

A node that keeps state across its inputs (fusion's pose, Bug2's M-line and hit point) loses
it when its process dies. With a `state_file` parameter it writes that state as JSON there, and
a restarted node reads it back. Writes are atomic (a reader never sees half a file); a missing
or unreadable file reads as None.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any


def write_state(path: str | Path, state: dict[str, Any]) -> None:
    """Replace the file at `path` with `state` as JSON, atomically."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(state))
    os.replace(tmp, path)


def read_state(path: str | Path) -> dict[str, Any] | None:
    """The state in `path`, or None if there is none or it is not a JSON object."""
    try:
        state = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    return state if isinstance(state, dict) else None
