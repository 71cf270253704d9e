"""What long work says to the person running it: one line per event on stderr."""

from __future__ import annotations

import sys


def log(msg: str) -> None:
    print(f"[imanip] {msg}", file=sys.stderr, flush=True)
