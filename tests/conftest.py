"""Suite-wide guards."""

from __future__ import annotations

import faulthandler
import sys

import pytest


def pytest_unconfigure(config: pytest.Config) -> None:
    # If anything still holds the interpreter open after the last test (a thread that never
    # ends), print every thread's stack after a minute so the log says what it is.
    faulthandler.dump_traceback_later(60, exit=False, file=sys.stderr)
