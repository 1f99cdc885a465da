"""Reading TOML config files with errors that name the file and what went wrong."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from omnizen.stack.runtime.errors import ConfigError


def read_toml(path: str | Path, what: str = "config file") -> dict[str, Any]:
    """Parse a TOML file; any failure is a ConfigError naming the file (and `what` it is)."""
    p = Path(path)
    try:
        return tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{p}: no such {what}") from None
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read {what}: {exc.strerror}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: invalid TOML: {exc}") from exc
